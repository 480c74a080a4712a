"""Embed and verify: the whole pipeline over (V, F) arrays.

embed:  partition → per-sub-mesh band basis → slots ← chips × bits → V_w = V + α Σ b_s x_s d
verify: check key vs original → align the suspect (registration + remeshing onto the
        original connectivity) → [compensate] → project the difference on each band →
        despread → sign → detector.

The paper's eight embedding steps (SPEC §2) collapse to the closed form used here,
V_W = V + α B_band W_d (1,1,1); ``tests/test_paper_steps.py`` checks the two agree.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .compensation import compensated_field, host_filters, is_untouched
from .defaults import (
    DEFAULT_BAND,
    DEFAULT_BITS,
    DEFAULT_PATCH_SIZE,
    DEFAULT_SCHEME,
    DEFAULT_STRENGTH,
    DEFAULT_TANGENT,
    DEFAULT_THRESHOLD,
)
from .detector import detect
from .errors import KeyMismatchError, ParameterError, PayloadError
from .key import Key
from .keyed import keyed_signs, keyed_uniform
from .mesh import (
    bbox_diagonal,
    connectivity_digest,
    geometry_summary,
    referenced_mask,
    unique_edges,
    validate_mesh,
    vertex_normals,
)
from .partition import local_laplacian, partition_vertices, submesh_edges, submesh_vertices
from .schemes import Scheme, SlotLayout, band_count, get_scheme, slot_layout
from .spectral import BandBasis, band_basis, band_checksum
from .version import __version__

Progress = Callable[[int, int], None]

# Sub-meshes with more missing vertices than this carry no vote (SPEC §3).
MAX_MISSING_FRACTION = 0.75
# Tangential-channel rows with |τ|² below this (normal ∥ the keyed axis) are not read.
MIN_TANGENT_WEIGHT = 1e-3


@dataclass
class SpectralFrame:
    """The original's partition and band bases, shared by embedding and extraction."""

    labels: np.ndarray               # (m,) int32
    vertices: list[np.ndarray]       # per sub-mesh global vertex indices
    bases: list[BandBasis]
    checksums: np.ndarray            # (P,)
    normals: np.ndarray              # (m, 3) unit normals of the original


def spectral_frame(V: np.ndarray, F: np.ndarray, labels: np.ndarray, scheme: Scheme,
                   band: float, progress: Progress | None = None) -> SpectralFrame:
    """Band bases of every sub-mesh of the original (V, F) under ``labels``.

    The eigen-decompositions run one after the other: OpenBLAS already uses both cores
    inside each, and a thread pool on top of it measured 3x slower here.
    """
    edges = submesh_edges(unique_edges(F), labels)
    verts = submesh_vertices(labels)
    P = len(verts)

    def one(p: int) -> BandBasis:
        L = local_laplacian(verts[p], edges[p])
        return band_basis(L, V[verts[p]], scheme.band_start, band_count(scheme, len(verts[p]),
                                                                          band))

    bases: list[BandBasis] = []
    for p in range(P):
        bases.append(one(p))
        if progress is not None:
            progress(p + 1, P)
    checksums = np.array([band_checksum(b, V[v]) for b, v in zip(bases, verts, strict=True)])
    return SpectralFrame(labels, verts, bases, checksums, vertex_normals(V, F))


def _direction(scheme: Scheme, normals: np.ndarray) -> np.ndarray:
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
    if not (strength > 0.0 and np.isfinite(strength)):
        raise ParameterError(f"strength must be a positive number, got {strength}")
    return float(strength)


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

    def apply(self, strength: float) -> tuple[np.ndarray, Key]:
        """``(V_w (m, 3) float64, key)`` at ``strength`` (a fraction of the diagonal)."""
        strength = _check_strength(strength)
        alpha = strength * self.diagonal
        V_w = self.V.copy()
        u = self.used
        V_w[u] += ((alpha * self.factor[u]) * self.field[u])[:, None] * self.direction[u]
        key = Key(strength=strength, alpha=alpha, **self.key_fields,
                  created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
        return V_w, key


def prepare_mark(V: np.ndarray, F: np.ndarray, *, seed: int = 0, bits: int = DEFAULT_BITS,
                 message: str | None = None, patch_size: int = DEFAULT_PATCH_SIZE,
                 band: float = DEFAULT_BAND, scheme: str = DEFAULT_SCHEME,
                 adaptive: bool | np.ndarray | None = None, tangent: float | None = None,
                 progress: Progress | None = None) -> PreparedMark:
    """Everything of ``embed`` but the strength: partition, bases, slots, directions.

    Arguments as for :func:`embed`; the result's ``apply(strength)`` gives what
    ``embed(..., strength=strength)`` gives.
    """
    V, F = validate_mesh(V, F)
    sch = get_scheme(scheme)
    if not (0.0 < band <= 1.0):
        raise ParameterError(f"band must be a fraction in (0, 1], got {band}")
    if patch_size < 8:
        raise ParameterError(f"patch size must be at least 8 vertices, got {patch_size}")
    if tangent is None:
        tangent = DEFAULT_TANGENT if sch.direction == "normal" else 0.0
    if not (np.isfinite(tangent) and tangent >= 0.0):
        raise ParameterError(f"tangent must be a number >= 0, got {tangent}")
    if tangent > 0 and sch.direction != "normal":
        raise ParameterError(f"the {sch.name!r} scheme already moves vertices along x, y and "
                             "z; tangent applies to the 'meshmark' scheme only")
    ecc_info: dict[str, Any] | None = None
    if message is not None:
        from .payload import encode_message

        watermark, ecc_info = encode_message(message)
    else:
        if bits < 2:
            raise ParameterError(f"bits must be at least 2, got {bits}")
        watermark = keyed_signs(seed, "watermark", bits)
    k = len(watermark)

    labels = partition_vertices(F, len(V), patch_size=patch_size, seed=seed, V_for_fallback=V)
    frame = spectral_frame(V, F, labels, sch, band, progress)
    sizes = [b.B.shape[1] for b in frame.bases]
    used = referenced_mask(F, len(V))
    if sum(sizes) < k:
        raise PayloadError(
            f"the mesh is too small for a {k}-bit payload: its bands hold only {sum(sizes)} "
            f"coefficients ({int(used.sum())} usable vertices); "
            "use fewer bits, a larger band or a shorter message"
        )
    if adaptive is True:
        adaptive = adaptive_factors(V, F, labels)
    elif adaptive is False:
        adaptive = None
    if adaptive is not None:
        adaptive = np.asarray(adaptive, dtype=np.float64)
        if adaptive.shape != (len(frame.bases),) or not np.all(adaptive > 0):
            raise ParameterError("adaptive strength needs one positive factor per sub-mesh")
    layout = slot_layout(sch, sizes, k, seed)
    direction = _direction(sch, frame.normals)
    gain = 0.0
    if tangent > 0:
        tau = tangent_field(frame.normals, seed)
        gain = tangent_gain(tau, used, tangent)
        direction = direction + gain * tau

    field_ = np.zeros(len(V))
    factor = np.ones(len(V))
    in_patch = np.zeros(len(V), dtype=bool)
    wm = watermark.astype(np.float64)
    for p, (verts, basis) in enumerate(zip(frame.vertices, frame.bases, strict=True)):
        bit, chip = layout.patch(p)
        x = np.where(bit >= 0, chip * wm[np.maximum(bit, 0)], 0.0)
        field_[verts] = basis.B @ x
        factor[verts] = 1.0 if adaptive is None else adaptive[p]
        in_patch[verts] = True
    key_fields = dict(
        scheme=sch.name, seed=int(seed), watermark=watermark.astype(np.int8),
        patch_size=int(patch_size), band=float(band), labels=labels,
        fingerprint=fingerprint(V, F), band_checksum=frame.checksums, message=message,
        ecc=ecc_info, adaptive=adaptive, tangent=gain, software=f"meshmark {__version__}",
    )
    return PreparedMark(V, F, field_, factor, direction, in_patch,
                        bbox_diagonal(V, used), key_fields)


def embed(V: np.ndarray, F: np.ndarray, *, seed: int = 0, bits: int = DEFAULT_BITS,
          message: str | None = None, strength: float = DEFAULT_STRENGTH,
          patch_size: int = DEFAULT_PATCH_SIZE, band: float = DEFAULT_BAND,
          scheme: str = DEFAULT_SCHEME, adaptive: bool | np.ndarray | None = None,
          tangent: float | None = None, progress: Progress | None = None
          ) -> tuple[np.ndarray, Key]:
    """Watermark a mesh. Returns ``(V_w (m,3) float64, key)``; V_w keeps the vertex order.

    V: (m, 3) float64 positions; F: (t, 3) int64 triangles.
    seed: secret integer; it determines the watermark bits (unless ``message`` is given),
    the METIS seed, the chips and the interleaving.
    bits: watermark length k. message: text payload (protected by an error-correcting
    code; sets k). strength: α as a fraction of the bounding-box diagonal.
    band: fraction of each sub-mesh's spectrum (lowest frequencies) that carries the mark.
    adaptive: True for the paper's adaptive strength (§4.2: per sub-mesh, α lower where
    the nonlinear diffusion measure is high, higher where it is low, at equal total
    distortion; see ``adaptive_factors``), or explicit (P,) multipliers of α.
    tangent: ``meshmark`` scheme only — RMS of the displacement along a keyed tangent field
    relative to the normal one (default ``DEFAULT_TANGENT``; 0 for a purely normal mark).
    progress: called as progress(done, total) over the sub-meshes.
    """
    _check_strength(strength)  # before the eigen-solves
    return prepare_mark(V, F, seed=seed, bits=bits, message=message, patch_size=patch_size,
                        band=band, scheme=scheme, adaptive=adaptive, tangent=tangent,
                        progress=progress).apply(strength)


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


def fingerprint(V: np.ndarray, F: np.ndarray) -> dict[str, Any]:
    """What the key remembers of the original: counts, edge-set digest, geometry summary."""
    return {
        "vertices": int(len(V)),
        "faces": int(len(F)),
        "referenced": int(referenced_mask(F, len(V)).sum()),
        "connectivity": connectivity_digest(F),
        "summary": [round(x, 12) for x in geometry_summary(V, F)],
    }


def check_original(V: np.ndarray, F: np.ndarray, key: Key) -> None:
    """Raise KeyMismatchError unless (V, F) is the mesh the key was made for."""
    fp = key.fingerprint
    if fp["vertices"] != len(V):
        raise KeyMismatchError(
            f"the key belongs to a mesh of {fp['vertices']} vertices, the original given "
            f"has {len(V)}: wrong original or wrong key"
        )
    if fp["connectivity"] != connectivity_digest(F):
        raise KeyMismatchError(
            "the original's connectivity differs from the key's (another mesh, or the same "
            "mesh triangulated differently): wrong original or wrong key"
        )
    ref = np.asarray(fp["summary"], dtype=np.float64)
    got = np.asarray(geometry_summary(V, F))
    scale = max(bbox_diagonal(V), float(np.abs(V).max()), 1e-300)
    if ref.shape != got.shape or np.abs(ref - got).max() > 1e-5 * scale:
        raise KeyMismatchError(
            "the original's geometry differs from the key's fingerprint: wrong original or "
            "wrong key (was the original itself modified?)"
        )


@dataclass
class VerifyResult:
    """Outcome of ``verify``; ``to_dict()`` gives the JSON of ``meshmark verify --json``."""

    present: bool
    correlation: float
    threshold: float
    bits: int
    bit_errors: int
    false_positive_probability: float
    message: str | None
    extracted: np.ndarray
    responses: np.ndarray
    missing_fraction: float
    scheme: str
    registration: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        r = self.responses
        return {
            "present": bool(self.present),
            "correlation": float(self.correlation),
            "threshold": float(self.threshold),
            "bits": int(self.bits),
            "bit_errors": int(self.bit_errors),
            "false_positive_probability": float(self.false_positive_probability),
            "message": self.message,
            "scheme": self.scheme,
            "missing_fraction": float(self.missing_fraction),
            "response_max": float(r.max()) if len(r) else 0.0,
            "response_count": int(len(r)),
            "extracted": "".join("1" if b > 0 else "0" for b in self.extracted),
            "registration": self.registration,
        }


def verify(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
           F_suspect: np.ndarray, key: Key, *, threshold: float = DEFAULT_THRESHOLD,
           progress: Progress | None = None) -> VerifyResult:
    """Is the key's watermark in the suspect mesh? (private: needs the original).

    The suspect may have any connectivity, pose and scale: it is registered onto the
    original and resampled on the original's vertices first (``align_suspect``).
    """
    V0, F0 = validate_mesh(V_original, F_original)
    Vs, Fs = validate_mesh(V_suspect, F_suspect)
    check_original(V0, F0, key)
    sch = get_scheme(key.scheme)
    frame = spectral_frame(V0, F0, key.labels, sch, key.band, progress)
    bad = np.flatnonzero(np.abs(frame.checksums - key.band_checksum) > 1e-6)
    if len(bad):
        raise KeyMismatchError(
            f"the spectral basis of {len(bad)} of {len(frame.bases)} sub-meshes differs from "
            f"the key's (first: sub-mesh {int(bad[0])}): wrong original, or a numerical "
            "library that disagrees with the one used at embedding"
        )
    V_hat, missing, reg_info = align_suspect(V0, F0, Vs, Fs)
    # normal-ray remeshing places vertices on the original's normal lines: nothing
    # tangential survives it, so the tangential channel is read only with a correspondence
    soft = extract_soft(sch, key, V0, F0, V_hat, missing, frame,
                        tangential=reg_info.get("method") != "icp+remesh")
    det = detect(np.where(soft >= 0, 1, -1), key.watermark, threshold=threshold, seed=key.seed)
    message = None
    if key.message is not None and key.ecc is not None:
        from .payload import decode_message

        message = decode_message(soft, key.ecc)
    used = referenced_mask(F0, len(V0))
    return VerifyResult(
        present=det.present, correlation=det.correlation, threshold=det.threshold,
        bits=key.bits, bit_errors=det.bit_errors,
        false_positive_probability=det.false_positive_probability, message=message,
        extracted=det.extracted, responses=det.responses,
        missing_fraction=float(missing[used].mean()) if used.any() else 0.0,
        scheme=sch.name, registration=reg_info,
    )


def align_suspect(V0: np.ndarray, F0: np.ndarray, Vs: np.ndarray, Fs: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Bring the suspect onto the original's vertices: (V_hat (m,3), missing (m,), info).

    Same connectivity (only positions attacked): the vertex correspondence is known, so
    the pose is undone in closed form and V_hat is the suspect's own vertices. Otherwise
    register (ICP with scale, affine for anisotropic), then recover the correspondence of
    a copy made of the original's own faces (re-ordered, cropped, also after smoothing:
    ``match_vertices``), else remesh by normal ray casting.
    """
    from .alignment.pose import same_faces, undo_pose

    if same_faces(F0, F_suspect=Fs, n_original=len(V0), n_suspect=len(Vs)):
        V_hat, info = undo_pose(V0, referenced_mask(F0, len(V0)), V_suspect=Vs)
        return V_hat, np.zeros(len(V0), dtype=bool), info
    from .alignment.registration import register_to
    from .alignment.remesh import match_vertices, remesh_onto

    reg = register_to(V0, F0, V_suspect=Vs, F_suspect=Fs)
    info = {"rms": float(reg.rms), "scale": float(reg.scale)}
    matched = match_vertices(V0, F0, V_suspect=reg.V, F_suspect=Fs)
    if matched is not None:
        return matched[0], matched[1], {"method": "icp+matching", **info}
    V_hat, missing = remesh_onto(V0, F0, V_suspect=reg.V, F_suspect=Fs)
    return V_hat, missing, {"method": "icp+remesh", **info}


# Ridge weight of the missing-data projection, per unit of missing fraction, relative to
# the mean squared norm of the restricted band vectors: band vectors restricted to the
# known part of a sub-mesh are far from orthogonal (condition numbers of 1e6 were
# measured after a 30 % crop), and a plain least-squares solve amplifies the remeshing
# noise by as much; with a handful of missing vertices, G is nearly I and needs none.
RIDGE = 1.0


def partial_projection(B_known: np.ndarray, s_known: np.ndarray, missing_fraction: float,
                       w_known: np.ndarray | None = None) -> np.ndarray:
    """Band coefficients (r,) of a field seen only on some vertices: ridge least squares.

    B_known: (n_k, r) band vectors restricted to the known vertices; s_known: (n_k,).
    w_known: (n_k,) weights of a field read as s = w·(B x) + √w·noise (the tangential
    channel, w = |τ|²): the weighted solve (Bᵀ W B) x = Bᵀ s. None: w = 1.
    """
    G = B_known.T @ B_known if w_known is None else B_known.T @ (w_known[:, None] * B_known)
    lam = RIDGE * missing_fraction * float(np.trace(G)) / max(len(G), 1)
    return np.linalg.solve(G + lam * np.eye(len(G)), B_known.T @ s_known)


@dataclass
class Channel:
    """One reading of the band field: residual s (m,), usable rows, weights, gain."""

    field: np.ndarray
    missing: np.ndarray              # (m,) bool, rows without a vote
    gain: float = 1.0                # amplitude of the mark in this channel, units of α
    weight: np.ndarray | None = None  # (m,) w of ``partial_projection``; None = 1


def extract_soft(sch: Scheme, key: Key, V0: np.ndarray, F0: np.ndarray, V_hat: np.ndarray,
                 missing: np.ndarray, frame: SpectralFrame, tangential: bool = False
                 ) -> np.ndarray:
    """(k,) soft bit estimates: per bit, the mean despread band response (units of α).

    tangential: the suspect's vertices correspond to the original's (no remeshing), so a
    ``meshmark`` key's tangential channel is read too and combined with the normal one,
    each weighted by its inverse noise variance.
    """
    direction = _direction(sch, frame.normals)
    bases = [b.B for b in frame.bases]
    if sch.compensate:
        rows = ~missing & referenced_mask(F0, len(V0))
        s = np.where(rows, ((V_hat - V0) * frame.normals).sum(axis=1), 0.0)
        untouched = is_untouched(s, rows, frame.vertices, bases)
        filters = [] if untouched else host_filters(V0, F0)
        field_, reliable = compensated_field(V0, frame.normals, V_hat, rows, filters,
                                             untouched=untouched)
        channels = [Channel(field_, missing | ~reliable)]
        if tangential and key.tangent > 0:
            tau = tangent_field(frame.normals, key.seed)
            w = (tau ** 2).sum(axis=1)
            rows_t = rows & (w >= MIN_TANGENT_WEIGHT)
            field_t, reliable_t = compensated_field(V0, tau, V_hat, rows_t, filters,
                                                    untouched=untouched)
            channels.append(Channel(field_t, ~reliable_t, key.tangent, w))
    else:
        # the paper: w = Bᵀ(V̂ − V)/α averaged over x, y and z
        channels = [Channel(((V_hat - V0) * direction).sum(axis=1) / 3.0, missing)]
    layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
    readings = [_read_channel(sch, key, frame, layout, ch) for ch in channels]
    if len(readings) == 1:
        return readings[0][0]
    # inverse-variance combination: y_c = x + e_c with var(e_c) ∝ σ_c² / (gain² w̄_c)
    precision = np.array([factor / max(var, 1e-300) for _, var, factor in readings])
    if not np.all(np.isfinite(precision)) or precision.sum() <= 0:
        return readings[0][0]
    return sum(p * y for p, (y, _, _) in zip(precision, readings, strict=True)) / precision.sum()


def _read_channel(sch: Scheme, key: Key, frame: SpectralFrame, layout: SlotLayout,
                  ch: Channel) -> tuple[np.ndarray, float, float]:
    """Soft bits (k,) of one channel, its noise variance per row, and its gain factor.

    The noise variance is that of the residual left after fitting the band (weighted
    for a weighted channel), per degree of freedom. In a weighted channel a sub-mesh's
    slots vote with its mean weight w̄_p, since their noise variance goes as 1 / w̄_p;
    the gain factor gain² × (mean vote weight) then scales the channel's precision.
    """
    k = key.bits
    total = np.zeros(k)
    votes = np.zeros(k)
    sq, dof, n_votes = 0.0, 0, 0
    for p, (verts, basis) in enumerate(zip(frame.vertices, frame.bases, strict=True)):
        known = ~ch.missing[verts]
        if sch.compensate and known.mean() < 1.0 - MAX_MISSING_FRACTION:
            continue
        a = key.alpha * (1.0 if key.adaptive is None else key.adaptive[p])
        if sch.compensate and (ch.weight is not None or not known.all()):
            B, s = basis.B[known], ch.field[verts][known]
            w = None if ch.weight is None else ch.weight[verts][known]
            x = partial_projection(B, s, 1.0 - known.mean(), w)
        else:
            B, s, w = basis.B, ch.field[verts], None
            x = B.T @ s
        e = s - (B @ x if w is None else w * (B @ x))
        sq += float((e ** 2).sum() if w is None else (e ** 2 / w).sum())
        dof += max(len(s) - len(x), 0)
        vote = 1.0 if w is None else float(w.mean())
        y = x / (a * ch.gain)
        bit, chip = layout.patch(p)
        ok = bit >= 0
        np.add.at(total, bit[ok], vote * chip[ok] * y[ok])
        np.add.at(votes, bit[ok], vote)
        n_votes += int(ok.sum())
    soft = np.divide(total, votes, out=np.zeros(k), where=votes > 0)
    var = sq / dof if dof > 0 else np.inf
    return soft, var, ch.gain ** 2 * (float(votes.sum()) / n_votes if n_votes else 0.0)
