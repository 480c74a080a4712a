"""The four watermarking schemes: where each puts its bits in the spectrum, and how.

All schemes share the partition, the key and the detector (SPEC §2); they differ in

* the band: which eigenvectors of each sub-mesh carry the mark,
* the slot layout: which bit each band coefficient ("slot") carries, with which chip,
* the direction of the displacement: the same offset on x, y and z (the paper and its
  two baselines) or along the original vertex normal (``meshmark``),
* extraction: a plain difference with the original (the paper), or attack compensation
  against the original before projecting (``meshmark``, SPEC §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .defaults import SCHEME_NAMES
from .errors import ParameterError
from .keyed import keyed_permutation, keyed_signs

OHBUCHI_SKIPPED = 5  # [6] keeps the lowest five coefficients for realignment


@dataclass(frozen=True)
class Scheme:
    """How one scheme uses the spectrum."""

    name: str
    band_start: int          # usable eigenvectors skipped before the band
    full_band: bool          # True: the band runs to the top of the spectrum
    direction: str           # "xyz" or "normal"
    spread: bool             # keyed ±1 chips on the slots
    interleave: bool         # bits scattered over all slots of the mesh (else per sub-mesh)
    compensate: bool         # fit the suspect as a filter of the original before projecting


SCHEMES: dict[str, Scheme] = {
    "paper": Scheme("paper", 0, False, "xyz", spread=False, interleave=False, compensate=False),
    "ohbuchi": Scheme("ohbuchi", OHBUCHI_SKIPPED, True, "xyz", spread=True, interleave=False,
                      compensate=False),
    "cayre": Scheme("cayre", 0, True, "xyz", spread=True, interleave=False, compensate=False),
    "meshmark": Scheme("meshmark", 0, False, "normal", spread=True, interleave=True,
                       compensate=True),
}
assert set(SCHEMES) == set(SCHEME_NAMES), "defaults.SCHEME_NAMES must list every scheme"


def get_scheme(name: str) -> Scheme:
    try:
        return SCHEMES[name]
    except KeyError:
        raise ParameterError(f"unknown scheme {name!r}; choose one of "
                             f"{', '.join(SCHEME_NAMES)}") from None


def band_count(scheme: Scheme, n: int, band: float) -> int | None:
    """Band size for a sub-mesh of n vertices (None = up to the top of the spectrum).

    Our reading of the paper's compression rank r: r = round(band · n), at least 1.
    """
    if scheme.full_band:
        return None
    return max(1, int(round(band * n)))


@dataclass(frozen=True)
class SlotLayout:
    """Which bit each slot carries, with which chip.

    bit: (S,) int64 bit index per slot, -1 = slot left unused.
    chip: (S,) float64 ±1.
    bounds: (P+1,) slot range of each sub-mesh: slots of p are bounds[p]:bounds[p+1].
    """

    bit: np.ndarray
    chip: np.ndarray
    bounds: np.ndarray

    def patch(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        s = slice(self.bounds[p], self.bounds[p + 1])
        return self.bit[s], self.chip[s]


def slot_layout(scheme: Scheme, band_sizes: list[int], k: int, seed: int) -> SlotLayout:
    """Assign bits and chips to the slots of every sub-mesh's band.

    * paper — W repeated over each band (d = ⌊r/k⌋ copies, SPEC §2 step 6); the sequence
      runs on into the next sub-mesh instead of restarting, so that when r < k every bit
      still gets its share of the mesh;
    * ohbuchi / cayre — bit i spread over a run of c = ⌊r/k⌋ consecutive coefficients
      (chip rate c, as in [6]) times a keyed ±1 chip; slots past c·k are unused; a band
      smaller than k falls back to the running sequence;
    * meshmark — every slot of the mesh carries bit perm(s) mod k (a keyed interleaving
      over all sub-meshes and frequencies, so that a cropped region or a destroyed
      frequency range costs every bit a little instead of some bits everything), times a
      keyed chip.
    """
    sizes = np.asarray(band_sizes, dtype=np.int64)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    S = int(bounds[-1])
    if scheme.interleave:
        bit = keyed_permutation(seed, "slots", S) % k
    else:
        bit = np.empty(S, dtype=np.int64)
        for p, r in enumerate(sizes):
            j = np.arange(r)
            running = (bounds[p] + j) % k
            if scheme.spread and r >= k:
                c = r // k
                bit[bounds[p] : bounds[p + 1]] = np.where(j < c * k, j // c, -1)
            else:
                bit[bounds[p] : bounds[p + 1]] = running
    if scheme.spread:
        chip = keyed_signs(seed, "chips", S).astype(np.float64)
    else:
        chip = np.ones(S)
    return SlotLayout(bit=bit, chip=chip, bounds=bounds)
