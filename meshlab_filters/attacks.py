"""Attacks that need MeshLab (SPEC §4), plus one entry point over every attack.

Same contract as :mod:`meshmark.evaluation.attacks`: ``fn(V, F, level, seed) -> (V', F')``, arrays
in, new arrays out (V' float64 (m', 3), F' int64 (t', 3)), inputs never modified.

* :func:`simplification` — quadric edge collapse, ``level`` = % of faces removed.
* :func:`subdivision` — one step, ``level`` = kind: ``midpoint``, ``loop``,
  ``butterfly`` (MeshLab filters), ``ls3_loop`` (MeshLab's least-squares Loop variant)
  or ``sqrt3`` (Kobbelt's √3, in numpy: MeshLab has no √3 filter).
* :func:`retopology` — isotropic explicit remeshing, ``level`` = target edge length as
  a multiple of the mean edge length.
* :func:`noise_then_simplify`, :func:`smooth_then_simplify` — the paper's combinations.

:func:`run_attack` runs any attack by name (numpy ones included) and
:data:`ATTACK_LEVELS` lists every attack with its levels (standard benchmark, the
paper's own, retopology), for the benchmark.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pymeshlab

from meshmark.errors import MeshmarkError
from meshmark.evaluation import attacks as core
from meshmark.evaluation.attacks import ATTACKS as CORE_ATTACKS
from meshmark.evaluation.attacks import AttackSpec, Mesh

__all__ = [
    "ALL_ATTACKS",
    "ATTACK_LEVELS",
    "MESHLAB_ATTACKS",
    "SUBDIVISION_KINDS",
    "attack_names",
    "noise_then_simplify",
    "parse_level",
    "retopology",
    "run_attack",
    "simplification",
    "smooth_then_simplify",
    "subdivision",
]

#: Subdivision kind -> pymeshlab filter name (None: done in numpy).
SUBDIVISION_KINDS: dict[str, str | None] = {
    "midpoint": "meshing_surface_subdivision_midpoint",
    "loop": "meshing_surface_subdivision_loop",
    "butterfly": "meshing_surface_subdivision_butterfly",
    "ls3_loop": "meshing_surface_subdivision_ls3_loop",
    "sqrt3": None,
}


#: Retopology edge lengths accepted (× the mean edge length): the face count grows as
#: 1/level², so a tiny level would ask MeshLab for billions of faces.
RETOPOLOGY_RANGE = (0.25, 100.0)

# --------------------------------------------------------------------------- helpers


def _meshset(V: np.ndarray, F: np.ndarray) -> pymeshlab.MeshSet:
    """A MeshSet holding a copy of (V, F) as its only (current) mesh."""
    V, F = core.coerce_mesh(V, F)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    return ms


def _result(ms: pymeshlab.MeshSet) -> Mesh:
    """(V float64 (m,3), F int64 (t,3)) copies of the MeshSet's current mesh."""
    m = ms.current_mesh()
    V = np.array(m.vertex_matrix(), dtype=np.float64)
    F = np.array(m.face_matrix(), dtype=np.int64).reshape(-1, 3)
    return V, F


def _apply(ms: pymeshlab.MeshSet, filter_name: str, **params: Any) -> None:
    """Run a pymeshlab filter, turning its failures into MeshmarkError."""
    try:
        getattr(ms, filter_name)(**params)
    except pymeshlab.PyMeshLabException as exc:
        raise MeshmarkError(f"MeshLab filter {filter_name} failed: {exc}") from None


def mean_edge_length(V: np.ndarray, F: np.ndarray) -> float:
    """Mean length of the unique edges of F (length units of V)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    e = np.unique(e[e[:, 0] != e[:, 1]], axis=0)
    if len(e) == 0:
        return 0.0
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


# --------------------------------------------------------------------------- attacks


def simplification(V: np.ndarray, F: np.ndarray, level: float = 50, seed: int = 0) -> Mesh:
    """Quadric edge collapse decimation removing ``level`` % of the faces (benchmark).

    MeshLab's ``meshing_decimation_quadric_edge_collapse`` with target face count
    round(t (1 − level/100)) and the options a careful attacker would pick to keep the
    model looking right: optimal vertex placement, normal preservation (no fold-overs),
    boundary preservation, planar quadrics (well-shaped triangles on flat parts) and
    auto-clean. Deterministic (``seed`` ignored). 0 ≤ level < 100.
    """
    p = core.number_level(level, "simplification")
    if p >= 100.0:
        raise MeshmarkError(f"simplification: level must be a percentage below 100, got {level!r}")
    ms = _meshset(V, F)
    t = ms.current_mesh().face_number()
    target = max(1, int(round(t * (1.0 - p / 100.0))))
    if target >= t:
        return _result(ms)
    _apply(ms, "meshing_decimation_quadric_edge_collapse", targetfacenum=target,
           qualitythr=0.3, preserveboundary=True, boundaryweight=1.0, preservenormal=True,
           preservetopology=False, optimalplacement=True, planarquadric=True,
           qualityweight=False, autoclean=True, selected=False)
    return _result(ms)


def subdivision(V: np.ndarray, F: np.ndarray, level: str = "loop", seed: int = 0) -> Mesh:
    """One subdivision step of the kind ``level`` (benchmark: midpoint, Loop, √3).

    Kinds: see :data:`SUBDIVISION_KINDS`. The MeshLab filters only split edges longer
    than their ``threshold``; it is set to an absolute 0 so that every edge is split
    (faces ×4). ``sqrt3`` is :func:`meshmark.evaluation.attacks.sqrt3_subdivision` (faces ×3).
    Deterministic (``seed`` ignored).
    """
    kind = str(level).lower().replace("-", "_").replace("√", "sqrt")
    if kind not in SUBDIVISION_KINDS:
        raise MeshmarkError(f"subdivision: unknown kind {level!r}; valid kinds: "
                            + ", ".join(SUBDIVISION_KINDS))
    filter_name = SUBDIVISION_KINDS[kind]
    if filter_name is None:
        return core.sqrt3_subdivision(V, F, None, seed)
    ms = _meshset(V, F)
    _apply(ms, filter_name, iterations=1, threshold=pymeshlab.PureValue(0.0), selected=False)
    return _result(ms)


def retopology(V: np.ndarray, F: np.ndarray, level: float = 1.0, seed: int = 0) -> Mesh:
    """Isotropic explicit remeshing at ``level`` × the mean edge length (a new topology).

    MeshLab's ``meshing_isotropic_explicit_remeshing``, 3 iterations of split /
    collapse / flip / tangential smoothing / reprojection, with the surface-distance
    check on (max 1 % of the bounding-box diagonal). Crease preservation is switched off
    (feature angle 180°): with MeshLab's default 30° the low-poly cow keeps ~40 % of its
    vertices fixed on "creases" (60°: 9 %, 90°: 2.6 %), whereas this attack is meant to
    move every vertex. The price is rounded sharp features: on cow the symmetric
    Hausdorff distance is ~1.7 % of the bounding-box diagonal (about one mean edge
    length), the RMS distance ~0.09 %; more iterations round more (5: 2.9 %). A vertex
    MeshLab cannot move (cow has one, non-manifold) stays put.
    Deterministic (``seed`` ignored). level in ``RETOPOLOGY_RANGE``.
    """
    f = core.number_level(level, "retopology", lo=RETOPOLOGY_RANGE[0], hi=RETOPOLOGY_RANGE[1])
    ms = _meshset(V, F)
    length = f * mean_edge_length(V, F)
    if length <= 0:
        raise MeshmarkError("retopology: the mesh has no edges of positive length")
    _apply(ms, "meshing_isotropic_explicit_remeshing", iterations=3, adaptive=False,
           selectedonly=False, targetlen=pymeshlab.PureValue(length), featuredeg=180.0,
           checksurfdist=True, maxsurfdist=pymeshlab.PercentageValue(1.0), splitflag=True,
           collapseflag=True, swapflag=True, smoothflag=True, reprojectflag=True)
    return _result(ms)


def noise_then_simplify(V: np.ndarray, F: np.ndarray, level: Any = (0.0025, 20),
                        seed: int = 0) -> Mesh:
    """The paper's fig. 18b: Gaussian noise, then simplification to 80 % of the faces.

    ``level`` = (σ as a fraction of d̄ — see :func:`meshmark.evaluation.attacks.gaussian_noise` —,
    % of faces removed), a pair or the text "0.0025,20". ``seed`` drives the noise.
    """
    sigma, removed = core.pair_level(level, "noise_then_simplify")
    V1, F1 = core.gaussian_noise(V, F, sigma, seed)
    return simplification(V1, F1, removed, seed)


def smooth_then_simplify(V: np.ndarray, F: np.ndarray, level: Any = (9, 20),
                         seed: int = 0) -> Mesh:
    """The paper's table 5: umbrella smoothing (λ = 1), then simplification.

    ``level`` = (iterations, % of faces removed), a pair or the text "9,20".
    The paper does not say which comes first; we smooth first. Deterministic.
    """
    it, removed = core.pair_level(level, "smooth_then_simplify")
    V1, F1 = core.umbrella_smoothing(V, F, it, seed)
    return simplification(V1, F1, removed, seed)


def decimate_smooth_pose(V: np.ndarray, F: np.ndarray, level: Any = (50, 3),
                         seed: int = 0) -> Mesh:
    """Issue 11's combined copy: decimate, smooth with MeshLab's Laplacian, re-pose.

    ``level`` = (% of faces removed, smoothing steps), a pair or the text "50,3":
    :func:`simplification`, then ``apply_coord_laplacian_smoothing`` (MeshLab's default
    cotangent weights, boundary smoothed too) for that many steps, then a random
    similarity (rotation, scale in [0.1, 10], translation; from ``seed``), the way a
    resampled and smoothed copy is re-posed in an asset library.
    """
    removed, steps = core.pair_level(level, "decimate_smooth_pose")
    if steps < 0 or steps != int(steps):
        raise MeshmarkError(f"decimate_smooth_pose: smoothing steps must be a count, "
                            f"got {steps!r}")
    V1, F1 = simplification(V, F, removed, seed)
    ms = _meshset(V1, F1)
    if steps:
        _apply(ms, "apply_coord_laplacian_smoothing", stepsmoothnum=int(steps),
               cotangentweight=True)
    V2, F2 = _result(ms)
    return core.similarity(V2, F2, None, seed)


# --------------------------------------------------------------------------- tables

#: The pymeshlab attacks, by name (same spec type as :data:`meshmark.evaluation.attacks.ATTACKS`).
MESHLAB_ATTACKS: dict[str, AttackSpec] = {
    s.name: s
    for s in [
        AttackSpec("simplification", simplification, (10, 30, 50, 70, 90, 95),
                   "% of faces removed", "quadric edge collapse decimation (MeshLab)",
                   "benchmark"),
        AttackSpec("subdivision", subdivision, ("midpoint", "loop", "sqrt3", "butterfly"),
                   "kind", "one subdivision step (MeshLab midpoint/Loop/butterfly, numpy √3)",
                   "benchmark"),
        AttackSpec("retopology", retopology, (1.0,), "× mean edge length",
                   "isotropic explicit remeshing at the given edge length (MeshLab)",
                   "extra"),
        AttackSpec("noise_then_simplify", noise_then_simplify, ((0.0025, 20),),
                   "(σ fraction of d̄, % of faces removed)",
                   "Gaussian noise, then simplification to 80 % of the faces", "paper"),
        AttackSpec("smooth_then_simplify", smooth_then_simplify,
                   ((9, 20), (8, 30), (7, 35), (25, 30)),
                   "(iterations, % of faces removed)",
                   "umbrella smoothing, then simplification (paper table 5)", "paper"),
        AttackSpec("decimate_smooth_pose", decimate_smooth_pose, ((50, 3),),
                   "(% of faces removed, Laplacian steps)",
                   "simplification, MeshLab cotangent Laplacian smoothing, then a random "
                   "similarity (issue 11)", "extra"),
    ]
}

#: Every attack, numpy and MeshLab, by name. ``sqrt3_subdivision`` is also reachable as
#: ``subdivision`` level ``sqrt3``; only the latter is listed in ATTACK_LEVELS.
ALL_ATTACKS: dict[str, AttackSpec] = {**CORE_ATTACKS, **MESHLAB_ATTACKS}

#: Every attack of SPEC §4 with its levels, for the benchmark. Attacks without a
#: strength have the single level None.
ATTACK_LEVELS: dict[str, list[Any]] = {
    name: list(spec.levels) for name, spec in ALL_ATTACKS.items()
    if name != "sqrt3_subdivision"
}


def attack_names() -> list[str]:
    """Every name :func:`run_attack` accepts, in the order ``meshmark attack list`` shows
    them (the one source of both that listing and the unknown-name error)."""
    return list(ALL_ATTACKS)


def _spec(name: str) -> AttackSpec:
    try:
        return ALL_ATTACKS[name]
    except KeyError:
        raise MeshmarkError(f"unknown attack {name!r}; valid attacks: "
                            + ", ".join(attack_names())) from None


def parse_level(name: str, text: str | None) -> Any:
    """Turn a command-line ``--level`` text into a level of attack ``name``.

    The type follows the attack's levels: a number (int for iteration counts, bits,
    basis sizes), a subdivision kind, or a pair "a,b". None stays None (default level).
    """
    spec = _spec(name)
    if text is None:
        return None
    sample = spec.levels[0]
    if sample is None:
        raise MeshmarkError(f"attack {name!r} takes no level")
    if isinstance(sample, str):
        return text
    if isinstance(sample, tuple):
        return core.pair_level(text, name)
    try:
        x = float(text)
    except ValueError:
        raise MeshmarkError(f"{name}: level must be a number ({spec.unit}), got {text!r}") from None
    if isinstance(sample, int) and not isinstance(sample, bool):
        if x != int(x):
            raise MeshmarkError(f"{name}: level must be an integer ({spec.unit}), got {text!r}")
        return int(x)
    return x


def run_attack(name: str, V: np.ndarray, F: np.ndarray, level: Any = None,
               seed: int = 0) -> Mesh:
    """Run attack ``name`` at ``level`` (None: the spec's default level) with ``seed``.

    Returns (V' float64 (m', 3), F' int64 (t', 3)); V and F are not modified. Raises
    MeshmarkError for an unknown name (listing the valid ones) or an invalid level.
    """
    spec = _spec(name)
    if level is None:
        level = spec.default
    return spec.function(V, F, level, int(seed))
