"""Reading the mark back: per-slot band readings of the aligned suspect (with attack
compensation and missing-data awareness), despreading them into soft bits, and the
key's sign units that the calibrated verdict correlates them with.

Inputs are the original (V0, F0), the suspect resampled on the original's vertices
(V_hat (m, 3), missing (m,)) and the original's ``SpectralFrame``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .compensation import compensated_field, host_filters, is_untouched
from .key import Key
from .keyed import keyed_signs
from .mesh import (
    MeshInfo,
)
from .schemes import Scheme, SlotLayout, slot_layout
from .watermark import SpectralFrame, direction_field, tangent_field

# Sub-meshes with more missing vertices than this carry no vote (SPEC §3).
MAX_MISSING_FRACTION = 0.75
# Tangential-channel rows with |τ|² below this (normal ∥ the keyed axis) are not read.
MIN_TANGENT_WEIGHT = 1e-3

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
    rhs = B_known.T @ s_known
    try:
        return np.linalg.solve(G + lam * np.eye(len(G)), rhs)
    except np.linalg.LinAlgError:
        # Rank-deficient with no ridge (every row known but fewer independent rows than
        # band vectors, e.g. a channel whose weights vanish on a whole part): the
        # minimum-norm solution reads what the rows determine instead of crashing.
        return np.linalg.lstsq(G + lam * np.eye(len(G)), rhs, rcond=None)[0]


@dataclass
class Channel:
    """One reading of the band field: residual s (m,), usable rows, weights, gain."""

    field: np.ndarray
    missing: np.ndarray              # (m,) bool, rows without a vote
    gain: float = 1.0                # amplitude of the mark in this channel, units of α
    weight: np.ndarray | None = None  # (m,) w of ``partial_projection``; None = 1


@dataclass
class SlotReadings:
    """The band readings of every slot of one channel, before despreading.

    Nothing here depends on the key's chips, slot permutation or bits (the calibrated
    verdict needs that: see ``sign_units``). S = total band slots, in ``SlotLayout`` order.

    value: (S,) r_s, band coefficient / amplitude — units of α × gain, so a clean copy
        reads r_s = chip_s · W[bit_s]; 0 where the slot has no vote.
    vote: (S,) vote weight of the slot (1, or its sub-mesh's mean channel weight w̄_p);
        0 = no vote (sub-mesh mostly missing).
    amplitude: (S,) the mark's amplitude in the coefficient, α_p × gain (mesh units).
    var: noise variance per row of the band-fit residual (mesh units²); inf = no residual.
    gain: the channel's gain (units of α).
    """

    value: np.ndarray
    vote: np.ndarray
    amplitude: np.ndarray
    var: float
    gain: float


def slot_readings(sch: Scheme, key: Key, V0: np.ndarray, F0: np.ndarray, V_hat: np.ndarray,
                  missing: np.ndarray, frame: SpectralFrame, tangential: bool = False, *,
                  resampled: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> list[SlotReadings]:
    """Per-channel slot readings of the suspect V_hat (m, 3) aligned on the original.

    tangential: the suspect's vertices correspond to the original's (no remeshing), so a
    ``meshmark`` key's tangential channel is read too (second entry).
    resampled: the registered suspect (V (n, 3), F (u, 3)) when V_hat came from
    normal-ray remeshing: a ``meshmark`` key is then also read at the suspect's own
    vertices (``vertex_readings``, last entry), where its surface is known exactly
    rather than through its facets.
    The key enters through its partition (``frame``), α, adaptive factors and tangent
    axis only — never through its chips, permutation or bits.
    """
    direction = direction_field(sch, frame.normals)
    bases = [b.B for b in frame.bases]
    if sch.compensate:
        info = frame.info if frame.info is not None else MeshInfo(V0, F0)
        rows = ~missing & info.referenced
        s = np.where(rows, ((V_hat - V0) * frame.normals).sum(axis=1), 0.0)
        untouched = is_untouched(s, rows, frame.vertices, bases)
        filters = [] if untouched else host_filters(V0, F0, P=info.averaging)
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
        out = [_read_channel(sch, key, frame, ch) for ch in channels]
        if resampled is not None:
            out.append(vertex_readings(key, V0, F0, *resampled, frame, filters))
        return out
    else:
        # the paper: w = Bᵀ(V̂ − V)/α averaged over x, y and z
        channels = [Channel(((V_hat - V0) * direction).sum(axis=1) / 3.0, missing)]
    return [_read_channel(sch, key, frame, ch) for ch in channels]


def despread(readings: list[SlotReadings], layout: SlotLayout, k: int) -> np.ndarray:
    """(k,) soft bit estimates: per bit, the mean despread slot reading (units of α).

    The channels (normal, tangential, suspect vertices) are combined with their inverse
    noise variances: y_c = x + e_c with
    var(e_c) ∝ σ_c² / (gain² w̄_c).
    """
    ok = layout.bit >= 0
    per_channel = []
    for rd in readings:
        used = ok & (rd.vote > 0)
        b = layout.bit[used]
        total = np.bincount(b, weights=rd.vote[used] * layout.chip[used] * rd.value[used],
                            minlength=k)
        votes = np.bincount(b, weights=rd.vote[used], minlength=k)
        soft = np.divide(total, votes, out=np.zeros(k), where=votes > 0)
        n_votes = int(used.sum())
        factor = rd.gain ** 2 * (float(votes.sum()) / n_votes if n_votes else 0.0)
        per_channel.append((soft, rd.var, factor))
    if len(per_channel) == 1:
        return per_channel[0][0]
    precision = np.array([factor / max(var, 1e-300) for _, var, factor in per_channel])
    if not np.all(np.isfinite(precision)) or precision.sum() <= 0:
        return per_channel[0][0]
    return sum(p * y for p, (y, _, _) in zip(precision, per_channel, strict=True)) / precision.sum()


def extract_soft(sch: Scheme, key: Key, V0: np.ndarray, F0: np.ndarray, V_hat: np.ndarray,
                 missing: np.ndarray, frame: SpectralFrame, tangential: bool = False, *,
                 resampled: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(k,) soft bit estimates: per bit, the mean despread band response (units of α).

    tangential: the suspect's vertices correspond to the original's (no remeshing), so a
    ``meshmark`` key's tangential channel is read too and combined with the normal one,
    each weighted by its inverse noise variance.
    """
    readings = slot_readings(sch, key, V0, F0, V_hat, missing, frame, tangential,
                             resampled=resampled)
    layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
    return despread(readings, layout, key.bits)


def slot_amplitudes(readings: list[SlotReadings]) -> np.ndarray:
    """(S,) a_s = Σ_c ρ_cs r_cs: each slot's readings over the channels, precision-weighted.

    ρ_cs = vote_cs × amplitude_cs² / var_c, the inverse noise variance of r_cs (the noise
    of a band coefficient is σ_c² / vote in mesh units, and r = coefficient / amplitude).
    Both channels read the same slot with the same chip, so they are summed per slot
    *before* the statistic is normalised: counting them as separate Rademacher terms
    would understate the statistic's variance and break the bound. Computed in log
    space and normalised to max ρ = 1, since var may be ~0 (an untouched copy).
    """
    S = len(readings[0].value)
    var = [rd.var for rd in readings]
    if not any(np.isfinite(v) for v in var):
        # no residual anywhere to estimate the noise from (a full-spectrum band, as in
        # ``cayre``, leaves none): weigh by vote and amplitude only
        var = [1.0] * len(readings)
    logs = []
    for rd, v in zip(readings, var, strict=True):
        voted = (rd.vote > 0) & (rd.amplitude > 0)
        lg = np.full(S, -np.inf)
        if np.isfinite(v):  # a channel without a noise estimate next to one with: no weight
            lg[voted] = (np.log(rd.vote[voted]) + 2.0 * np.log(rd.amplitude[voted])
                         - np.log(max(v, 1e-300)))
        logs.append(lg)
    top = max((float(lg.max()) for lg in logs), default=-np.inf)
    a = np.zeros(S)
    if not np.isfinite(top):
        return a
    for rd, lg in zip(readings, logs, strict=True):
        a += np.exp(lg - top) * rd.value
    return a


def sign_units(sch: Scheme, layout: SlotLayout, watermark: np.ndarray, amplitudes: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """The key's independent ±1 signs and their readings: ((n,) c_u, (n,) a_u).

    Spread schemes: one unit per used slot, c_s = chip_s · W[bit_s]. The chips are i.i.d.
    keyed ±1 per slot (``slot_layout``: SHA-256 stream "chips", independent of the
    "slots" permutation and of W), so given the slot→bit map and W — even a message's
    code word — the c_s are i.i.d. Rademacher. The paper scheme has no chips: the slots
    of a bit share its sign, so the units are the bits, a_i = Σ_{s: bit s = i} a_s; they
    are Rademacher only when W is the keyed random watermark (``signs_are_keyed``).
    """
    ok = layout.bit >= 0
    W = np.asarray(watermark, dtype=np.float64)
    if sch.spread:
        return layout.chip[ok] * W[layout.bit[ok]], amplitudes[ok]
    A = np.bincount(layout.bit[ok], weights=layout.chip[ok] * amplitudes[ok],
                    minlength=len(W))
    return W, A


def signs_are_keyed(sch: Scheme, key: Key) -> bool:
    """Are the key's sign units i.i.d. Rademacher (so that ``false_alarm_bound`` holds)?"""
    if sch.spread:
        return True
    return bool(np.array_equal(np.asarray(key.watermark),
                               keyed_signs(key.seed, "watermark", key.bits)))


def _read_channel(sch: Scheme, key: Key, frame: SpectralFrame, ch: Channel) -> SlotReadings:
    """Slot readings of one channel, and its noise variance per row.

    The noise variance is that of the residual left after fitting the band (weighted
    for a weighted channel), per degree of freedom. In a weighted channel a sub-mesh's
    slots vote with its mean weight w̄_p, since their noise variance goes as 1 / w̄_p.
    """
    S = sum(b.B.shape[1] for b in frame.bases)
    value, vote, amplitude = np.zeros(S), np.zeros(S), np.zeros(S)
    sq, dof, start = 0.0, 0, 0
    for p, (verts, basis) in enumerate(zip(frame.vertices, frame.bases, strict=True)):
        slots = slice(start, start + basis.B.shape[1])
        start += basis.B.shape[1]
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
        value[slots] = x / (a * ch.gain)
        vote[slots] = 1.0 if w is None else float(w.mean())
        amplitude[slots] = a * ch.gain
    var = sq / dof if dof > 0 else np.inf
    return SlotReadings(value, vote, amplitude, var, ch.gain)


# Suspect-vertex channel (a resampled suspect: ``vertex_readings``).
# Suspect vertices farther than this many of the original's mean edge lengths from the
# original surface are not read (the bound of normal-ray remeshing, for the same reason).
VERTEX_MAX_DISTANCE = 4.0
# Ridge of the per-sub-mesh least squares, relative to the mean diagonal of ΦᵀΦ: the
# band functions sampled at fewer suspect vertices than slots (a 90 % simplification)
# are rank-deficient, and even well-sampled ones are far from orthogonal.
VERTEX_RIDGE = 0.1
# Sub-meshes with fewer suspect vertices than this fraction of their slots carry no vote.
VERTEX_MIN_ROWS = 0.5
# Re-locations of the suspect's vertices at their fitted source points (a fixed-point
# iteration; ``vertex_readings``). Measured on camel's table-5 row (umbrella ×9, then
# 20 % simplification): T 2.6 with none, 5.5 / 12.5 / 15.5 / 18.0 / 18.4 after 1 / 2 /
# 3 / 5 / 6; each costs one closest-point search and one fit.
SOURCE_ITERATIONS = 6
# The re-locations stop early once no fitted displacement changes by more than this
# many of the original's mean edge lengths. Conservative: a copy simplified by 50 %
# (cow) still runs all six, a re-topologised one stops after two or three.
SOURCE_TOLERANCE = 1e-3


def _locate(V0: np.ndarray, F0: np.ndarray, normals: np.ndarray, at: np.ndarray,
            q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of ``at`` (n, 3) on the original, and the offsets of q there.

    Returns (corners (n, 3) original vertices of each point's face, bary (n, 3),
    d (n,) = n(p)·(q − p) along the interpolated unit normal, dist (n,) = |q − p|,
    p (n, 3), n (n, 3)).
    """
    from .alignment.closest import closest_points

    face, bary, p = closest_points(V0, F0, at)
    corners = F0[face]
    n = (bary[:, :, None] * normals[corners]).sum(axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return corners, bary, ((q - p) * n).sum(axis=1), np.linalg.norm(q - p, axis=1), p, n


def _interpolation(corners: np.ndarray, bary: np.ndarray, m: int) -> sp.csr_matrix:
    """(n, m) barycentric interpolation of per-vertex fields at the located points."""
    rows = np.repeat(np.arange(len(corners)), 3)
    return sp.csr_matrix((bary.ravel(), (rows, corners.ravel())), shape=(len(corners), m))


def vertex_readings(key: Key, V0: np.ndarray, F0: np.ndarray, V_suspect: np.ndarray,
                    F_suspect: np.ndarray, frame: SpectralFrame,
                    filters: list[np.ndarray]) -> SlotReadings:
    """Slot readings of a resampled suspect, read at its own vertices (``read_at_vertices``).

    With host filters, read twice — without and with the suspect's own smoothing
    families (``compensation.SUSPECT_DEPTH``) — and keep the reading whose band fit
    leaves the smaller residual variance: the families are what a copy smoothed after
    its resampling needs (fandisk decimated then smoothed: T 3.8 → 12.2, residual
    0.34 → 0.024 α²), but on a copy smoothed before it they steer the source points
    wrong (fandisk umbrella ×25 then 30 % simplification: T 5.0 → 1.6, residual 0.021 →
    0.44 α²). The residual does not depend on the key's signs, so choosing by it keeps
    the false-alarm bound (benchmarks/resample_smooth.py; docs/ROBUSTNESS.md).
    """
    from .compensation import SUSPECT_DEPTH

    depths = [0, SUSPECT_DEPTH] if filters and SUSPECT_DEPTH > 0 else [0]
    readings = [read_at_vertices(key, V0, F0, V_suspect, F_suspect, frame, filters,
                                 suspect_depth=d) for d in depths]
    return min(readings, key=lambda rd: rd.var)


def read_at_vertices(key: Key, V0: np.ndarray, F0: np.ndarray, V_suspect: np.ndarray,
                     F_suspect: np.ndarray, frame: SpectralFrame,
                     filters: list[np.ndarray], *, suspect_depth: int = 0) -> SlotReadings:
    """Slot readings of a resampled suspect, read at its own vertices.

    V_suspect (n, 3), F_suspect (u, 3): the suspect registered onto the original (any
    connectivity). Each suspect vertex q_j is located on the original surface (closest
    point p_j, face and barycentric weights β_j, ``alignment.closest``), its normal
    offset d_j = n(p_j)·(q_j − p_j) is what the mark and the attack moved there, and the
    fields of the original's vertices enter as their barycentric interpolation M at the
    p_j: the compensation regressors (d ≈ M X c, trimmed as in ``fit_residual``), then
    per sub-mesh the band, d − M X c ≈ Φ_p x_p with Φ_p = M[:, sub-mesh p] B_p, by ridge
    least squares. Unlike normal-ray remeshing this reads no flat facet of the suspect
    (a facet cuts a chord through the curved original: an error of the suspect's edge
    length squared times the curvature, at the scale of the band).

    Source points: a smoothing moves vertices along the surface too, so the closest
    point p_j of a smoothed vertex is not where it came from, and the regressors,
    evaluated at p_j, miss the host's motion by its tangential drift times their
    gradient (3.6 α per slot on camel's table-5 row, against the mark's ±1 α). The fit
    is therefore repeated (``SOURCE_ITERATIONS``) with each vertex located from
    q_j − D̂(p_j), the fitted host displacement undone (``fitted_displacement``): the
    point it came from. Unattacked or only resampled copies have D̂ ≈ 0 and read the same.

    Smoothing after the resampling (decimate, then smooth) moves the host with the
    suspect's own neighbourhoods, which no combination of the original's operators
    spans: with suspect_depth > 0 the fit also has the suspect's smoothing families
    applied to the source points (``compensation.suspect_filters``, recomputed at each
    re-location), and their fitted motion is undone with the original's.

    Nothing depends on the key's chips, permutation or bits (``SlotReadings``). vote
    = the mean diagonal of Φ_pᵀΦ_p: the inverse noise variance of a coefficient, per
    unit of row variance, as vote is for the other channels.
    """
    from .alignment.remesh import mean_edge_length
    from .compensation import (
        field_regressors,
        fit_coefficients,
        fitted_displacement,
        suspect_filters,
    )

    Vs = np.asarray(V_suspect, dtype=np.float64)
    used = np.flatnonzero(np.bincount(np.asarray(F_suspect).ravel(), minlength=len(Vs)) > 0)
    q = Vs[used]
    corners, bary, d, dist, p, n = _locate(V0, F0, frame.normals, q, q)
    edge = mean_edge_length(V0, F0)
    ok = dist <= VERTEX_MAX_DISTANCE * edge
    q, corners, bary, d, p, n = q[ok], corners[ok], bary[ok], d[ok], p[ok], n[ok]
    rows = used[ok]
    M = _interpolation(corners, bary, len(V0))
    e = d
    if filters:
        R = field_regressors(V0, frame.normals, filters)
        K = R.shape[1]

        def fit(d, M, p, n):
            """Fit d on the host regressors; (residual, inliers, fitted motion (n, 3))."""
            X = Vs.copy()  # the suspect with its read vertices at their source points
            X[rows] = p
            Ys = [Y[rows] for Y in suspect_filters(X, F_suspect, suspect_depth)]
            cols = [M @ R] + [n * Y for Y in Ys]
            e, keep, coef = fit_coefficients(d, np.hstack(cols))
            step = M @ fitted_displacement(V0, frame.normals, filters, coef[:K])
            for j, Y in enumerate(Ys):
                step = step + Y * coef[K + 3 * j: K + 3 * j + 3]
            return e, keep, step

        e, keep, step = fit(d, M, p, n)
        for _ in range(SOURCE_ITERATIONS):
            corners, bary, d, _, p, n = _locate(V0, F0, frame.normals, q - step, q)
            M = _interpolation(corners, bary, len(V0))
            previous = step
            e, keep, step = fit(d, M, p, n)
            if np.abs(step - previous).max() <= SOURCE_TOLERANCE * edge:
                break  # the source points no longer move: later steps read the same
        corners, bary, e = corners[keep], bary[keep], e[keep]
    owner = frame.labels[corners[np.arange(len(e)), np.argmax(bary, axis=1)]]
    S = sum(b.B.shape[1] for b in frame.bases)
    value, vote, amplitude = np.zeros(S), np.zeros(S), np.zeros(S)
    local = np.full(len(V0), -1)
    sq, dof, start = 0.0, 0, 0
    for q_, (verts, basis) in enumerate(zip(frame.vertices, frame.bases, strict=True)):
        r = basis.B.shape[1]
        slots = slice(start, start + r)
        start += r
        J = np.flatnonzero(owner == q_)
        if r == 0 or len(J) < VERTEX_MIN_ROWS * r:  # r = 0: a sub-mesh without a band
            continue
        local[verts] = np.arange(len(verts))
        li = local[corners[J]]  # (nJ, 3), -1 = a corner in another sub-mesh
        Phi = (np.where(li >= 0, bary[J], 0.0)[:, :, None]
               * basis.B[np.maximum(li, 0)]).sum(axis=1)
        local[verts] = -1
        G = Phi.T @ Phi
        g = float(np.trace(G)) / r
        x = np.linalg.solve(G + VERTEX_RIDGE * g * np.eye(r), Phi.T @ e[J])
        res = e[J] - Phi @ x
        sq += float(res @ res)
        dof += max(len(J) - r, 0)
        a = key.alpha * (1.0 if key.adaptive is None else key.adaptive[q_])
        value[slots], vote[slots], amplitude[slots] = x / a, g, a
    var = sq / dof if dof > 0 else np.inf
    return SlotReadings(value, vote, amplitude, var, 1.0)
