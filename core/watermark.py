"""Embedding over (V, F) arrays, and what embedding and verification share (the spectral
frame, directions, the key's fingerprint of the original).

embed:  partition → per-sub-mesh band basis → slots ← chips × bits → V_w = V + α Σ b_s x_s d
verify: ``meshmark.verification`` (reading the mark: ``meshmark.extraction``).

The paper's eight embedding steps (SPEC §2) collapse to the closed form used here,
V_W = V + α B_band W_d (1,1,1); ``tests/test_paper_steps.py`` checks the two agree.
"""

from __future__ import annotations

import datetime as _dt
import secrets
from collections.abc import Callable, Iterator
from contextlib import closing
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .defaults import (
    DEFAULT_BAND,
    DEFAULT_BITS,
    DEFAULT_PATCH_SIZE,
    DEFAULT_SCHEME,
    DEFAULT_STRENGTH,
    DEFAULT_TANGENT,
    MAX_AUTO_BAND,
    MIN_AUTO_BITS,
    MIN_SLOTS_PER_BIT,
)
from .errors import KeyMismatchError, ParameterError, PayloadError
from .key import Key
from .keyed import keyed_signs, keyed_uniform
from .mesh import (
    MeshInfo,
    bbox_diagonal,
    validate_mesh,
)
from .params import (
    check_band,
    check_bits,
    check_message,
    check_patch_size,
    check_seed,
    check_strength,
    check_tangent,
)
from .partition import partition_vertices, submesh_edges, submesh_vertices
from .schemes import Scheme, SlotLayout, band_count, get_scheme, slot_layout
from .spectral import BandBasis, band_size_bound, submesh_bands
from .version import __version__

Progress = Callable[[int, int], None]

@dataclass
class SpectralFrame:
    """The original's partition and band bases, shared by embedding and extraction.

    ``bases`` is empty in a streamed frame (``band_stream``), whose bases are computed
    one sub-mesh at a time and dropped after use; ``checksums`` is then filled as the
    stream runs.
    """

    labels: np.ndarray               # (m,) int32
    vertices: list[np.ndarray]       # per sub-mesh global vertex indices
    bases: list[BandBasis]
    checksums: np.ndarray            # (P,)
    normals: np.ndarray              # (m, 3) unit normals of the original
    edges: list[np.ndarray] = field(default_factory=list, repr=False)  # (e_p, 2) per p
    counts: list[int | None] = field(default_factory=list, repr=False)  # band size asked
    info: MeshInfo | None = field(default=None, repr=False)  # the original's, cached


def band_stream(V: np.ndarray, F: np.ndarray, labels: np.ndarray, scheme: Scheme,
                band: float, *, info: MeshInfo | None = None) -> SpectralFrame:
    """A frame without its bases: partition, normals, per-sub-mesh edges and band sizes.

    Iterate its bases with ``frame_bases``; ``spectral_frame`` is the materialised form.
    info: the original's ``MeshInfo`` when the caller has one (edges, normals).
    """
    info = MeshInfo(V, F) if info is None else info
    edges = submesh_edges(info.edges, labels)
    verts = submesh_vertices(labels)
    counts = [band_count(scheme, len(v), band) for v in verts]
    return SpectralFrame(labels, verts, [], np.zeros(len(verts)), info.vertex_normals,
                         edges, counts, info)


def frame_bases(frame: SpectralFrame, V: np.ndarray, scheme: Scheme, *,
                jobs: int | None = None, progress: Progress | None = None
                ) -> Iterator[tuple[int, BandBasis]]:
    """Yield (p, basis of sub-mesh p) in order, filling ``frame.checksums[p]`` on the way.

    The eigen-solves run on ``jobs`` threads (None = all cores), one BLAS thread each,
    so the result is bitwise the same for every ``jobs`` (``spectral.submesh_bands``).
    """
    bands = submesh_bands(V, frame.vertices, frame.edges, scheme.band_start, frame.counts,
                          jobs=jobs, progress=progress)
    with closing(bands):  # restores the BLAS threads even when the consumer stops early
        for p, (basis, checksum) in enumerate(bands):
            frame.checksums[p] = checksum
            yield p, basis


def spectral_frame(V: np.ndarray, F: np.ndarray, labels: np.ndarray, scheme: Scheme,
                   band: float, progress: Progress | None = None, *,
                   jobs: int | None = None, info: MeshInfo | None = None) -> SpectralFrame:
    """Band bases of every sub-mesh of the original (V, F) under ``labels``, all held.

    Memory: Σ_p n_p × r_p floats (about 8·band·patch_size bytes per vertex). The
    eigen-solves run on ``jobs`` threads (None = all cores), one BLAS thread each: with
    a multi-threaded BLAS under one solve at a time, OpenBLAS spin-waited on a shared
    machine and was 30-50x slower (docs/BENCHMARKS.md).
    """
    frame = band_stream(V, F, labels, scheme, band, info=info)
    frame.bases = [b for _, b in frame_bases(frame, V, scheme, jobs=jobs, progress=progress)]
    frame.edges = []  # O(edges) of memory that nothing needs once the bases are made
    return frame


def direction_field(scheme: Scheme, normals: np.ndarray) -> np.ndarray:
    """(n, 3) displacement direction per vertex for a unit field value."""
    if scheme.direction == "normal":
        return normals
    return np.ones_like(normals)


def tangent_field(normals: np.ndarray, seed: int) -> np.ndarray:
    """(m, 3) tangent field τ = u − (u·n) n of a keyed unit axis u (|τ| = sin ∠(u, n)).

    Smooth wherever the normals are, and never renormalised, so that it fades out
    instead of flipping where the normal is parallel to u.
    """
    u = 2.0 * keyed_uniform(seed, "tangent", 3) - 1.0
    u /= np.linalg.norm(u)
    return u - (normals @ u)[:, None] * normals


def tangent_gain(tau: np.ndarray, used: np.ndarray, tangent: float) -> float:
    """Gain g so that the RMS of g·|τ| over the used vertices is ``tangent``."""
    ms = float((tau[used] ** 2).sum(axis=1).mean()) if used.any() else 0.0
    return tangent / ms ** 0.5 if ms > 0 else 0.0


def _check_strength(strength: float) -> float:
    return check_strength(strength)


def _fresh_seed(seed: int | None) -> int:
    """The caller's seed, or a fresh secret one: a default seed would let anyone who knows
    it regenerate the watermark (two default embeddings would be byte-identical)."""
    return secrets.randbits(63) if seed is None else check_seed(seed)


# The float64 displacement actually written may differ from the intended one by at most
# this fraction (RMS): below it the strength is too small for the coordinates' magnitude
# (a mesh far from the origin, or a tiny strength) and the mark would not be readable.
MAX_ROUNDING_ERROR = 0.01


@dataclass(frozen=True)
class Capacity:
    """What the capacity-aware defaults chose for a mesh (``choose_capacity``).

    slots: band coefficients planned over all sub-meshes at ``band``; bits: payload
    length k; slots_per_bit = slots / k. band_widened / bits_reduced: whether the
    defaults (``DEFAULT_BAND``, ``DEFAULT_BITS``) were changed because the default band
    held fewer than ``MIN_SLOTS_PER_BIT`` slots per bit.
    """

    band: float
    bits: int
    slots: int
    band_widened: bool = False
    bits_reduced: bool = False

    @property
    def slots_per_bit(self) -> float:
        return self.slots / max(self.bits, 1)

    @property
    def changed(self) -> bool:
        return self.band_widened or self.bits_reduced

    def note(self) -> str:
        """One line for the front ends, e.g. "small mesh: band widened to 0.2 (9.1 slots
        per bit)"; empty when nothing was changed."""
        what = []
        if self.band_widened:
            what.append(f"band widened to {self.band:.3g}")
        if self.bits_reduced:
            what.append(f"bits reduced to {self.bits}")
        if not what:
            return ""
        return f"small mesh: {' / '.join(what)} ({self.slots_per_bit:.1f} slots per bit)"

    def to_dict(self) -> dict[str, Any]:
        return {"band": self.band, "bits": self.bits, "slots": self.slots,
                "band_widened": self.band_widened, "bits_reduced": self.bits_reduced}


# Step of the band search of the capacity-aware defaults.
_AUTO_BAND_STEP = 0.025


def planned_slots(sch: Scheme, sizes: list[int], band: float) -> int | None:
    """Band coefficients of sub-meshes of ``sizes`` vertices at ``band``, before solving
    (an upper bound, ``band_size_bound``); None for the full-spectrum baselines."""
    total = 0
    for n in sizes:
        b = band_size_bound(n, sch.band_start, band_count(sch, n, band))
        if b is None:
            return None
        total += b
    return total


def choose_capacity(sch: Scheme, sizes: list[int], k: int, *, band: float | None,
                    bits: int | None, message: bool) -> Capacity | None:
    """The band and payload length for sub-meshes of ``sizes`` vertices.

    ``band``/``bits`` None = not asked for: the defaults, changed when the default band
    holds fewer than ``MIN_SLOTS_PER_BIT`` slots per bit — a mark with two or three slots
    per bit is embedded but does not survive the standard attacks. The band is widened
    first (in steps of ``_AUTO_BAND_STEP``, up to ``MAX_AUTO_BAND``), then, for a keyed
    watermark of a spread scheme only, the bits are reduced (not below
    ``MIN_AUTO_BITS``). A message's length is its code's and never changes; its code
    already repeats each data bit.
    An explicit value is never changed. None for the full-spectrum baselines, whose
    band sizes are known only after solving.
    """
    b = DEFAULT_BAND if band is None else float(band)
    slots = planned_slots(sch, sizes, b)
    if slots is None:
        return None
    widened = reduced = False
    if band is None:
        while slots < MIN_SLOTS_PER_BIT * k and b + 1e-12 < MAX_AUTO_BAND:
            b = min(MAX_AUTO_BAND, round(b + _AUTO_BAND_STEP, 6))
            slots = planned_slots(sch, sizes, b) or 0
            widened = True
    # Fewer bits cost nothing only where every slot carries its own keyed chip (the
    # calibrated verdict counts slots); without chips (``paper``) the key's independent
    # signs are the bits themselves and fewer bits cap the statistic (T ≤ √k).
    if bits is None and not message and sch.spread and slots < MIN_SLOTS_PER_BIT * k:
        fewer = max(MIN_AUTO_BITS, min(k, slots // MIN_SLOTS_PER_BIT))
        reduced = fewer < k
        k = fewer
    return Capacity(b, k, slots, widened, reduced)


@dataclass
class PreparedMark:
    """An embedding computed once, applied at any strength (``apply``).

    The displacement is linear in the strength: V_w = V + α·a_v·f_v·d_v with α =
    strength × bounding-box diagonal, f (m,) the band field at unit α, a (m,) the
    adaptive multiplier of each vertex's sub-mesh (1 without adaptive strength) and
    d (m, 3) the direction (normal plus keyed tangent, or (1, 1, 1)). Vertices outside
    every sub-mesh (unreferenced) have f = 0 and do not move. A strength search (e.g.
    ``embed --max-mrms``) prepares once and applies many strengths.
    """

    V: np.ndarray                  # (m, 3) float64 original positions
    F: np.ndarray                  # (t, 3) int64 triangles
    field: np.ndarray              # (m,) float64 band field at unit α
    factor: np.ndarray             # (m,) float64 adaptive multiplier per vertex
    direction: np.ndarray          # (m, 3) float64 displacement direction
    used: np.ndarray               # (m,) bool, vertices in a sub-mesh
    diagonal: float                # bounding-box diagonal of the referenced vertices
    key_fields: dict[str, Any]     # every Key field but strength, alpha and created
    capacity: Capacity | None = None  # what the capacity-aware defaults chose

    def apply(self, strength: float) -> tuple[np.ndarray, Key]:
        """``(V_w (m, 3) float64, key)`` at ``strength`` (a fraction of the diagonal)."""
        strength = _check_strength(strength)
        alpha = strength * self.diagonal
        V_w = self.V.copy()
        u = self.used
        move = ((alpha * self.factor[u]) * self.field[u])[:, None] * self.direction[u]
        V_w[u] += move
        # what float64 kept of the displacement: a strength whose move is lost in the
        # coordinates' rounding writes a mark that its own verify cannot read
        size = float(np.sqrt((move ** 2).sum()))
        lost = float(np.sqrt(((V_w[u] - self.V[u] - move) ** 2).sum()))
        if not size > 0 or not np.isfinite(size) or lost > MAX_ROUNDING_ERROR * size:
            raise ParameterError(
                f"strength {strength:g} is too small for this mesh: its displacement is "
                "lost in the rounding of the coordinates (is the mesh far from the "
                "origin?); use a larger strength")
        key = Key(strength=strength, alpha=alpha, **self.key_fields,
                  created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
        return V_w, key


def prepare_mark(V: np.ndarray, F: np.ndarray, *, seed: int | None = None,
                 bits: int | None = None,
                 message: str | None = None, patch_size: int = DEFAULT_PATCH_SIZE,
                 band: float | None = None, scheme: str = DEFAULT_SCHEME,
                 adaptive: bool | np.ndarray | None = None, tangent: float | None = None,
                 progress: Progress | None = None, jobs: int | None = None) -> PreparedMark:
    """Everything of ``embed`` but the strength: partition, bases, slots, directions.

    Arguments as for :func:`embed`; the result's ``apply(strength)`` gives what
    ``embed(..., strength=strength)`` gives. Memory: each sub-mesh's basis is dropped
    once its field is added (when the band sizes are known before solving: every scheme
    but the full-spectrum baselines); the result holds O(m) arrays. ``bits``/``band``
    None: the capacity-aware defaults (``choose_capacity``); the result's ``capacity``
    and the key's ``extra["capacity"]`` say what was chosen.
    """
    V, F = validate_mesh(V, F)
    sch = get_scheme(scheme)
    seed = _fresh_seed(seed)
    band = None if band is None else check_band(band)
    patch_size = check_patch_size(patch_size)
    if tangent is None:
        tangent = DEFAULT_TANGENT if sch.direction == "normal" else 0.0
    tangent = check_tangent(tangent)
    if tangent > 0 and sch.direction != "normal":
        raise ParameterError(f"the {sch.name!r} scheme already moves vertices along x, y and "
                             "z; tangent applies to the 'meshmark' scheme only")
    ecc_info: dict[str, Any] | None = None
    watermark: np.ndarray | None = None  # a message's code word; keyed bits come later
    if message is not None:
        from .payload import encode_message

        watermark, ecc_info = encode_message(check_message(message))
    elif bits is not None:
        bits = check_bits(bits)

    info = MeshInfo(V, F)
    labels = partition_vertices(F, len(V), patch_size=patch_size, seed=seed, V_for_fallback=V,
                                edges=info.edges)
    sizes = np.bincount(labels[labels >= 0]).tolist() if (labels >= 0).any() else []
    k_asked = len(watermark) if watermark is not None else (DEFAULT_BITS if bits is None
                                                             else int(bits))
    capacity = choose_capacity(sch, sizes, k_asked, band=band, bits=bits,
                               message=message is not None)
    if capacity is not None:
        band = capacity.band
        if message is None:
            bits = capacity.bits
    band = DEFAULT_BAND if band is None else float(band)
    if watermark is None:
        watermark = keyed_signs(seed, "watermark", DEFAULT_BITS if bits is None else bits)
    k = len(watermark)
    frame = band_stream(V, F, labels, sch, band, info=info)
    P = len(frame.vertices)
    used = info.referenced
    if adaptive is True:
        adaptive = adaptive_factors(V, F, labels)
    elif adaptive is False:
        adaptive = None
    if adaptive is not None:
        adaptive = np.asarray(adaptive, dtype=np.float64)
        if adaptive.shape != (P,) or not np.all(adaptive > 0):
            raise ParameterError("adaptive strength needs one positive factor per sub-mesh")
    direction = direction_field(sch, frame.normals)
    gain = 0.0
    if tangent > 0:
        tau = tangent_field(frame.normals, seed)
        gain = tangent_gain(tau, used, tangent)
        direction = direction + gain * tau
    wm = watermark.astype(np.float64)

    def too_small(sizes: list[int]) -> PayloadError:
        return PayloadError(
            f"the mesh is too small for a {k}-bit payload: its bands hold only {sum(sizes)} "
            f"coefficients ({int(used.sum())} usable vertices); "
            "use fewer bits, a larger band (--band, up to 1) or a shorter message"
        )

    field_ = np.zeros(len(V))

    def add_field(p: int, basis: BandBasis, layout: SlotLayout) -> None:
        bit, chip = layout.patch(p)
        x = np.where(bit >= 0, chip * wm[np.maximum(bit, 0)], 0.0)
        field_[frame.vertices[p]] = basis.B @ x

    # Streamed: the slot layout needs every band size before the first field, and the
    # sizes are known before solving except when repeated eigenvalues leave a band short
    # (or the band runs to the top of the spectrum). So plan with the bounds, add each
    # sub-mesh's field as soon as its basis is made, and drop the basis; a sub-mesh that
    # turns out short starts the held-bases path below from scratch.
    done = False
    bounds = [band_size_bound(len(v), sch.band_start, c)
              for v, c in zip(frame.vertices, frame.counts, strict=True)]
    planned = None if None in bounds else [int(b or 0) for b in bounds]
    if planned is not None and sum(planned) >= k:
        layout = slot_layout(sch, planned, k, seed)
        done = True
        with closing(frame_bases(frame, V, sch, jobs=jobs, progress=progress)) as bases:
            for p, basis in bases:
                if basis.B.shape[1] != planned[p]:
                    done = False
                    break
                add_field(p, basis, layout)
    if not done:  # band sizes known only after the solves: hold every basis
        held = spectral_frame(V, F, labels, sch, band, progress, jobs=jobs, info=info)
        frame.checksums = held.checksums
        sizes = [b.B.shape[1] for b in held.bases]
        if sum(sizes) < k:
            raise too_small(sizes)
        layout = slot_layout(sch, sizes, k, seed)
        field_[:] = 0.0
        for p, basis in enumerate(held.bases):
            add_field(p, basis, layout)
        del held
    factor = np.ones(len(V))
    in_patch = np.zeros(len(V), dtype=bool)
    for p, verts in enumerate(frame.vertices):
        factor[verts] = 1.0 if adaptive is None else adaptive[p]
        in_patch[verts] = True
    key_fields = dict(
        scheme=sch.name, seed=int(seed), watermark=watermark.astype(np.int8),
        patch_size=int(patch_size), band=float(band), labels=labels,
        fingerprint=fingerprint(V, F, info=info), band_checksum=frame.checksums, message=message,
        ecc=ecc_info, adaptive=adaptive, tangent=gain, software=f"meshmark {__version__}",
        extra={} if capacity is None or not capacity.changed
        else {"capacity": capacity.to_dict()},
    )
    return PreparedMark(V, F, field_, factor, direction, in_patch,
                        bbox_diagonal(V, used), key_fields, capacity)


def embed(V: np.ndarray, F: np.ndarray, *, seed: int | None = None, bits: int | None = None,
          message: str | None = None, strength: float = DEFAULT_STRENGTH,
          patch_size: int = DEFAULT_PATCH_SIZE, band: float | None = None,
          scheme: str = DEFAULT_SCHEME, adaptive: bool | np.ndarray | None = None,
          tangent: float | None = None, progress: Progress | None = None,
          jobs: int | None = None) -> tuple[np.ndarray, Key]:
    """Watermark a mesh. Returns ``(V_w (m,3) float64, key)``; V_w keeps the vertex order.

    V: (m, 3) float64 positions; F: (t, 3) int64 triangles.
    seed: secret integer in [0, 2**63); it determines the watermark bits (unless
    ``message`` is given), the METIS seed, the chips and the interleaving. None (the
    default) draws a fresh secret one (``secrets.randbits(63)``); it is recorded in the
    key. Pass one only for reproducible tests.
    bits: watermark length k. message: text payload (protected by an error-correcting
    code; sets k). strength: α as a fraction of the bounding-box diagonal.
    band: fraction of each sub-mesh's spectrum (lowest frequencies) that carries the mark.
    bits/band None: ``DEFAULT_BITS``/``DEFAULT_BAND``, adapted to a small mesh's
    capacity (``choose_capacity``; recorded in the key's ``extra["capacity"]``).
    adaptive: True for the paper's adaptive strength (§4.2: per sub-mesh, α lower where
    the nonlinear diffusion measure is high, higher where it is low, at equal total
    distortion; see ``adaptive_factors``), or explicit (P,) multipliers of α.
    tangent: ``meshmark`` scheme only — RMS of the displacement along a keyed tangent field
    relative to the normal one (default ``DEFAULT_TANGENT``; 0 for a purely normal mark).
    progress: called as progress(done, total) over the sub-meshes.
    jobs: threads for the per-sub-mesh eigen-solves (None = all cores); the result is
    the same for every value.

    Raises ParameterError for an option outside its range (``meshmark.params``; the
    message names the range), MeshError for an unusable mesh, PayloadError when the mesh
    is too small for the payload.
    """
    _check_strength(strength)  # before the eigen-solves
    return prepare_mark(V, F, seed=seed, bits=bits, message=message, patch_size=patch_size,
                        band=band, scheme=scheme, adaptive=adaptive, tangent=tangent,
                        progress=progress, jobs=jobs).apply(strength)


# Exponent of the adaptive strength: α_p ∝ (mean diffusion / diffusion_p)^γ.
ADAPTIVE_EXPONENT = 0.5


def adaptive_factors(V: np.ndarray, F: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(P,) per-sub-mesh strength multipliers from the paper's diffusion measure.

    Rough sub-meshes (high mean |A(v)|, eq. 7) hide a displacement less well than smooth
    ones in the paper's reading, so they get a lower α, smooth ones a higher one:
    a_p ∝ (d̄ / d_p)^γ, clipped to [1/3, 3], then scaled so that Σ n_p a_p² = Σ n_p —
    the same total squared displacement as the uniform strength.
    """
    from .diffusion import submesh_diffusion

    d = submesh_diffusion(V, F, labels)
    n = np.bincount(labels[labels >= 0], minlength=len(d)).astype(np.float64)
    ref = float((d * n).sum() / n.sum())
    a = np.clip((ref / np.maximum(d, 1e-12 * ref)) ** ADAPTIVE_EXPONENT, 1 / 3, 3)
    return a * np.sqrt(n.sum() / (n * a * a).sum())


def fingerprint(V: np.ndarray, F: np.ndarray, *, info: MeshInfo | None = None
                ) -> dict[str, Any]:
    """What the key remembers of the original: counts, edge-set digest, geometry summary."""
    info = MeshInfo(V, F) if info is None else info
    return {
        "vertices": int(len(V)),
        "faces": int(len(F)),
        "referenced": int(info.referenced.sum()),
        "connectivity": info.connectivity_digest,
        "summary": [round(x, 12) for x in info.geometry_summary],
    }


def check_original(V: np.ndarray, F: np.ndarray, key: Key, *,
                   info: MeshInfo | None = None) -> None:
    """Raise KeyMismatchError unless (V, F) is the mesh the key was made for."""
    fp = key.fingerprint
    if fp["vertices"] != len(V):
        raise KeyMismatchError(
            f"the key belongs to a mesh of {fp['vertices']} vertices, the original given "
            f"has {len(V)}: wrong original or wrong key"
        )
    info = MeshInfo(V, F) if info is None else info
    if fp["connectivity"] != info.connectivity_digest:
        raise KeyMismatchError(
            "the original's connectivity differs from the key's (another mesh, or the same "
            "mesh triangulated differently): wrong original or wrong key"
        )
    ref = np.asarray(fp["summary"], dtype=np.float64)
    got = np.asarray(info.geometry_summary)
    scale = max(bbox_diagonal(V), float(np.abs(V).max()), 1e-300)
    if ref.shape != got.shape or np.abs(ref - got).max() > 1e-5 * scale:
        raise KeyMismatchError(
            "the original's geometry differs from the key's fingerprint: wrong original or "
            "wrong key (was the original itself modified?)"
        )
