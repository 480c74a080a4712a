"""The one source of meshmark's defaults, read by the library and by every front end
(command line, pymeshlab filters, Blender panels). Nothing else hard-codes these."""

from __future__ import annotations

#: Watermark length k (bits) when no message is given.
DEFAULT_BITS = 32
#: Vertices per METIS sub-mesh (SPEC §2 step 1).
DEFAULT_PATCH_SIZE = 500
#: Fraction of each sub-mesh's spectrum (lowest frequencies) that carries the mark.
DEFAULT_BAND = 0.1
#: Capacity-aware defaults (small meshes): when neither ``bits`` nor ``band`` is given and
#: the default band holds fewer than this many slots (band coefficients) per bit, the
#: band is widened (up to ``MAX_AUTO_BAND``), then the bits are reduced (down to
#: ``MIN_AUTO_BITS``). Measured in docs/ROBUSTNESS.md, "Small and multi-part meshes".
MIN_SLOTS_PER_BIT = 13
#: Widest band the capacity-aware defaults choose; higher coefficients are the first a
#: smoothing or a simplification removes.
MAX_AUTO_BAND = 0.2
#: Fewest bits the capacity-aware defaults reduce a keyed watermark to.
MIN_AUTO_BITS = 16
#: The scheme used unless another is asked for; SCHEME_NAMES lists them all, in the
#: order front ends show them (the default first).
DEFAULT_SCHEME = "meshmark"
SCHEME_NAMES = ("meshmark", "paper", "ohbuchi", "cayre")
#: Relative strength (fraction of the bounding-box diagonal). Chosen so that the default
#: embedding on the shared models lands near MRMS 0.02 % (see docs/BENCHMARKS.md).
DEFAULT_STRENGTH = 0.00065
#: Range the ``max_mrms`` strength search looks in (fractions of the diagonal), and the
#: range every front end accepts for an explicit strength: above 0.05 the mark visibly
#: wrecks the surface; below 1e-6 it drowns in the float32 rounding of binary files.
STRENGTH_RANGE = (1e-6, 0.05)
# RMS of the ``meshmark`` scheme's tangential displacement relative to its normal one.
# MRMS, the benchmark's distortion budget, hardly sees motion along the surface, and the
# xyz schemes spend it: the paper's (1, 1, 1) offset is on average 2/3 tangential, √2
# times its normal part, which is why they beat a purely normal mark under strong
# Gaussian noise at equal MRMS (docs/RESULTS.md). √2 matches them. The tangential part is
# read only when the suspect keeps the vertex correspondence (remeshing projects it out).
DEFAULT_TANGENT = 2.0 ** 0.5
#: The paper's bit-correlation threshold (SPEC §2; the paper's protocol, used when a
#: threshold is asked for explicitly).
DEFAULT_THRESHOLD = 0.8
#: The calibrated verdict's limit on the false-alarm probability (SPEC §3): present ⇔ the
#: probability that a mesh not carrying this key's mark scores as high is at most this.
DEFAULT_MAX_FALSE_POSITIVE = 1e-6
#: Random watermarks in the detector response (the paper's figures).
RESPONSE_COUNT = 499
#: One line about each scheme, for the front ends' menus and help.
SCHEME_DESCRIPTIONS = {
    "meshmark": "Spread-spectrum scheme with attack compensation (recommended)",
    "paper": "The 2009 paper's scheme: bits repeated over the low band",
    "ohbuchi": "Baseline (Ohbuchi 2002): uncompressed spectrum, lowest five coefficients kept",
    "cayre": "Baseline (Cayre 2003): like Ohbuchi, band starting at the lowest coefficient",
}

# -- limits on what a caller may ask for (meshmark.params checks them, in the core, so
# every front end refuses the same values with the same message naming the range) -------
#: Watermark length k: at least 2 bits; at most 16,384 (the detector correlates the
#: extracted bits with RESPONSE_COUNT random watermarks: 499 × 16,384 float64 = 65 MB; a
#: 255-byte message takes 4,124 bits).
BITS_RANGE = (2, 16384)
#: Vertices per sub-mesh: each sub-mesh's spectrum is a dense eigen-decomposition, whose
#: memory grows as the square of this (5,000 vertices: 200 MB).
PATCH_SIZE_RANGE = (8, 5000)
#: The meshmark scheme's relative tangential RMS (DEFAULT_TANGENT ≈ 1.41).
TANGENT_RANGE = (0.0, 4.0)
#: Bit-correlation threshold of the detector: (0, 1] (a threshold <= 0 calls noise present).
THRESHOLD_RANGE = (0.0, 1.0)
#: ``max_mrms`` distortion budget, in % of the bounding-box diagonal.
MAX_MRMS_RANGE = (1e-4, 1.0)
#: The budget a front end proposes when its user switches the MRMS budget on (Blender's
#: panel; the command line has none: ``--max-mrms`` is off unless given) — the MRMS the
#: default strength was chosen to land near.
SUGGESTED_MAX_MRMS = 0.02
#: Largest |coordinate| of a mesh: beyond it squared distances and the key's JSON
#: fingerprint overflow float64.
MAX_COORDINATE = 1e150
