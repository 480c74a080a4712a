"""The distortion an embedding caused, against the original: MRMS (numpy/scipy, the
benchmark's measure without pymeshlab) and MSDM2 (``meshmark.evaluation.msdm2``); the
MRMS budget of front ends without pymeshlab (``mrms_budget``) and the per-vertex
displacement of the heat maps (``vertex_displacement``).

MSDM2 costs far more than MRMS (it computes curvatures at three scales over the whole
surface); above ``MSDM2_MAX_VERTICES`` referenced vertices ``embed_distortion`` skips it
unless asked explicitly, and says so in ``msdm2_skipped`` (docs/REPORT.md has the
measured costs).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..budget import search_strength
from ..defaults import STRENGTH_RANGE
from ..errors import MeshmarkError, ParameterError
from ..mesh import bbox_diagonal, referenced_mask, validate_mesh
from ..params import check_max_mrms

if TYPE_CHECKING:
    from ..usecases import Budget
    from ..watermark import PreparedMark

__all__ = ["MAX_SAMPLES", "MIN_SAMPLES", "MSDM2_MAX_VERTICES", "embed_distortion", "mrms_budget",
           "mrms_percent", "vertex_displacement"]

#: Samples of the surface for the MRMS-like distance: clip(3 × faces, MIN, MAX).
MIN_SAMPLES, MAX_SAMPLES = 30_000, 300_000
#: Above this many referenced vertices MSDM2 is skipped by default: it was measured at
#: ~2 s on cow (2,903 vertices) and ~16 s on the Stanford bunny (35,947) on two shared
#: cores, roughly linear, so ~25 s at the cap (docs/REPORT.md).
MSDM2_MAX_VERTICES = 50_000
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

def _surface_samples(V: np.ndarray, F: np.ndarray, n: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic area-uniform points (the scheme of meshlab_filters.distance, so the
    two MRMS values are comparable): systematic sampling of the cumulative area.

    Returns (P (n, 3), triangle (n,), barycentric weights (n, 3))."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    cdf = np.cumsum(area)
    q = (np.arange(n) + 0.5) * (cdf[-1] / n)
    tri = np.minimum(np.searchsorted(cdf, q, side="right"), len(F) - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u1 = np.clip(np.where(area[tri] > 0, (q - (cdf[tri] - area[tri])) / area[tri], 0.5),
                     0, 1)
    u2 = (np.arange(n) * _GOLDEN) % 1.0
    s = np.sqrt(u1)
    bary = np.stack([1 - s, s * (1 - u2), s * u2], axis=1)
    P = bary[:, :1] * A[tri] + bary[:, 1:2] * B[tri] + bary[:, 2:] * C[tri]
    return P, tri, bary


def _pair(V: np.ndarray, V_w: np.ndarray, F: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checked (V, V_w, F): two positions of one connectivity."""
    V, F = validate_mesh(V, F)
    V_w, _ = validate_mesh(V_w, F)
    if V_w.shape != V.shape:
        raise MeshmarkError(f"marked mesh has {len(V_w)} vertices, the original {len(V)}")
    return V, V_w, F


def _n_samples(F: np.ndarray) -> int:
    return int(np.clip(3 * len(F), MIN_SAMPLES, MAX_SAMPLES))


def _surface_distances(V: np.ndarray, V_w: np.ndarray, F: np.ndarray, n: int
                       ) -> tuple[float, float]:
    """(max of the two one-sided RMS distances, largest sampled distance), mesh units."""
    from ..evaluation.msdm2 import closest_points

    one_sided = []
    worst = 0.0
    for A, B in ((V, V_w), (V_w, V)):
        P, tri, bary = _surface_samples(A, F, n)
        Q, _, _ = closest_points(P, B, F)
        # both meshes share F, so the same barycentric point of the other mesh bounds the
        # distance from above; closest_points' candidate search can miss the true nearest
        # triangle on slivers (measured on cow: a 0.27 % "Hausdorff" for a 0.13 % move)
        twin = (bary[:, :, None] * B[F[tri]]).sum(axis=1)
        d = np.minimum(np.linalg.norm(P - Q, axis=1), np.linalg.norm(P - twin, axis=1))
        one_sided.append(float(np.sqrt((d ** 2).mean())))
        worst = max(worst, float(d.max()))
    return max(one_sided), worst


def mrms_percent(V: np.ndarray, V_w: np.ndarray, F: np.ndarray) -> float:
    """MRMS between (V, F) and (V_w, F), % of the original's bbox diagonal — the measure
    of :func:`embed_distortion` (numpy/scipy, no pymeshlab)."""
    V, V_w, F = _pair(V, V_w, F)
    diag = bbox_diagonal(V, referenced_mask(F, len(V)))
    return 100.0 * _surface_distances(V, V_w, F, _n_samples(F))[0] / diag


def mrms_budget(max_mrms: float) -> Budget:
    """The ``budget`` of ``meshmark.usecases.embed_and_save`` for an MRMS limit (% of the
    bbox diagonal) measured by :func:`mrms_percent` — for front ends without pymeshlab
    (Blender); the MeshLab side's ``meshlab_filters.budget.mrms_budget`` measures with
    pymeshlab. Both search with ``meshmark.budget.search_strength``. The budget returns
    (strength, achieved MRMS %); ParameterError when even the lowest strength exceeds it.
    """
    max_mrms = check_max_mrms(max_mrms)  # before any work

    def choose(prepared: PreparedMark) -> tuple[float, float]:
        V, F = prepared.V, prepared.F
        try:
            s, achieved = search_strength(lambda s: mrms_percent(V, prepared.apply(s)[0], F),
                                          max_mrms, lo=STRENGTH_RANGE[0],
                                          hi=STRENGTH_RANGE[1])
        except ValueError as exc:
            raise ParameterError(f"max MRMS {max_mrms:g} %: {exc}") from None
        return float(s), float(achieved)

    return choose


def vertex_displacement(V: np.ndarray, V_w: np.ndarray) -> np.ndarray:
    """(m,) |V_w − V| per vertex, in mesh units: the heat map of where a mark sits (the
    report's figure, ``embed --preview``, Blender's heat-map colours)."""
    V = np.asarray(V, dtype=np.float64)
    V_w = np.asarray(V_w, dtype=np.float64)
    if V.shape != V_w.shape or V.ndim != 2 or V.shape[1:] != (3,):
        raise MeshmarkError(f"marked mesh has {len(V_w)} vertices, the original {len(V)}")
    return np.linalg.norm(V_w - V, axis=1)


def embed_distortion(V: np.ndarray, V_w: np.ndarray, F: np.ndarray, *,
                     msdm2: bool | None = None) -> dict[str, Any]:
    """How much an embedding moved the surface, against the original.

    Args:
        V: (m, 3) original positions; V_w: (m, 3) marked positions; F: (t, 3) triangles.
        msdm2: also compute MSDM2 (``meshmark.evaluation.msdm2.msdm2``, Lavoué 2011);
            None (default): only up to ``MSDM2_MAX_VERTICES`` referenced vertices.

    Returns {"mrms_percent": max of the two one-sided RMS surface distances (area-uniform
    samples → closest point on the other surface, ``evaluation.msdm2.closest_points``),
    % of the original's bbox diagonal — the benchmark's MRMS, computed without pymeshlab;
    "hausdorff_percent": the largest sampled distance, %; "max_displacement_percent" and
    "rms_displacement_percent": vertex displacement |V_w − V| over the referenced
    vertices, %; "msdm2": in [0, 1] (0 = identical) or None; "msdm2_skipped": why it is
    None (or None); "samples": per side; "method": a one-line description}.
    """
    V, V_w, F = _pair(V, V_w, F)
    used = referenced_mask(F, len(V))
    diag = bbox_diagonal(V, used)
    n = _n_samples(F)
    mrms, worst = _surface_distances(V, V_w, F, n)
    disp = np.linalg.norm(V_w - V, axis=1)[used]
    out: dict[str, Any] = {
        "mrms_percent": 100.0 * mrms / diag,
        "hausdorff_percent": 100.0 * worst / diag,
        "max_displacement_percent": 100.0 * float(disp.max()) / diag,
        "rms_displacement_percent": 100.0 * float(np.sqrt((disp ** 2).mean())) / diag,
        "msdm2": None,
        "msdm2_skipped": None,
        "samples": n,
        "method": "MRMS = max of the two one-sided RMS point-to-surface distances over "
                  f"{n} area-uniform samples per side (numpy/scipy, no pymeshlab)",
    }
    n_used = int(used.sum())
    if msdm2 is None and n_used > MSDM2_MAX_VERTICES:
        out["msdm2_skipped"] = (f"{n_used} vertices > {MSDM2_MAX_VERTICES} "
                                "(meshmark.report.MSDM2_MAX_VERTICES): too slow")
    elif msdm2 is False:
        out["msdm2_skipped"] = "not asked for"
    else:
        from ..evaluation.msdm2 import msdm2 as _msdm2

        out["msdm2"] = float(_msdm2(V, F, V_w, F))
    return out

