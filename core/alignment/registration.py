"""Registration of a suspect mesh onto the original (extraction step (i) of the paper, §3.2).

The suspect is an attacked copy of the original: moved by a similarity (any rotation, uniform
scale 0.1–10, translation), possibly stretched (the paper's ×2-in-Z-then-20°-about-Y attack),
cropped by a plane, simplified, noised or smoothed. ``register_to`` finds the map that puts it
back into the original's frame, in three stages:

1. *Initial alignment.* The area-weighted surface moments of both meshes give principal frames;
   every one of the 24 proper signed axis permutations between them is a rotation hypothesis,
   combined with a few scales (cropping shrinks the suspect's spread, so the moment ratio
   over-estimates the scale). Each hypothesis gets a few trimmed point-to-point ICP steps and a
   two-sided trimmed nearest-neighbour score; the best ones are refined further.
2. *Similarity ICP*, point-to-plane, against the original's vertices and face centroids with
   their normals, trimming outliers (the part of the original that a crop removed never
   attracts suspect points, because correspondences go suspect → original).
3. *Affine refinement* (when allowed): ICP over affine maps with pairs in both directions
   (so the map cannot squash the suspect), started from the similarity and, when the
   similarity residual is large, from a solid-moment whitening of both meshes (which reduces
   a stretch to a rotation, found by the search of stage 1). Kept only when it halves the
   residual and its stretch is plausible:
   a stretch leaves a residual of the order of the stretch itself, whereas the watermark or
   noise leave residuals that no global affine map can explain, so the similarity is kept.

Decisions are taken on a few thousand suspect points; only the chosen map is polished on up to
20,000 (point-to-plane converges quadratically, so a pure similarity comes back to round-off).

When the suspect has exactly the original's faces (only positions attacked), vertex i of the
suspect is vertex i of the original, and a closed-form Procrustes fit on those pairs replaces
the search: it is exact for a pure similarity.

All distances are in the original's units. numpy/scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MeshError
from ..mesh import referenced_mask
from .icp import make_target, register_icp, rms_inliers
from .pose import fit_pose, same_faces


@dataclass
class Registration:
    """Result of ``register_to``; maps suspect coordinates into the original's frame.

    ``transform(X) = X @ linear.T + translation`` where ``linear`` is ``affine`` when the affine
    refinement was accepted, else ``scale * rotation``.

    Attributes:
        V: (n, 3) float64, all suspect vertices mapped into the original's frame.
        scale: uniform scale of the similarity part (for an affine map, ``|det|^(1/3)``).
        rotation: (3, 3) proper rotation of the similarity part (closest rotation for affine).
        translation: (3,) translation, original units.
        affine: (3, 3) general linear part when accepted, else None.
        rms: RMS point-to-surface residual of the inlier suspect vertices, original units.
        inlier_fraction: fraction of the sampled suspect vertices within the inlier threshold
            (3 robust standard deviations of the residual, at least 1e-3 of the original's
            bounding-box diagonal) of the original surface.
    """

    V: np.ndarray
    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    affine: np.ndarray | None
    rms: float
    inlier_fraction: float

    @property
    def linear(self) -> np.ndarray:
        """(3, 3) linear part of the map."""
        if self.affine is not None:
            return self.affine
        return self.scale * self.rotation

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Map (k, 3) suspect coordinates into the original's frame; returns (k, 3) float64."""
        X = np.asarray(X, dtype=np.float64)
        return X @ self.linear.T + self.translation


def _register_paired(
    Vs: np.ndarray, Vo: np.ndarray, ref: np.ndarray, diag: float, allow_affine: bool,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None, float, float]:
    """Closed-form fit when suspect vertex i is original vertex i (same faces): the pose
    rule of ``pose.fit_pose`` (the one ``verify`` uses), turned into a map suspect →
    original. Residuals are the pairwise distances; returns (s, R, t, affine or None, rms,
    inlier fraction).
    """
    pose = fit_pose(Vo, ref, V_suspect=Vs, allow_affine=allow_affine)
    s, R, t, affine = pose.inverse()
    X = Vs[ref] @ (affine if affine is not None else s * R).T + t
    rms, inl = rms_inliers(np.linalg.norm(X - Vo[ref], axis=1), diag)
    return s, R, t, affine, rms, inl


def register_to(
    V_original: np.ndarray,
    F_original: np.ndarray,
    *,
    V_suspect: np.ndarray,
    F_suspect: np.ndarray,
    allow_affine: bool = True,
    seed: int = 0,
) -> Registration:
    """Align a suspect mesh onto the original.

    Args:
        V_original: (m, 3) original vertex positions.
        F_original: (t, 3) int original faces.
        V_suspect: (n, 3) suspect vertex positions, any units/frame.
        F_suspect: (u, 3) int suspect faces.
        allow_affine: try a general affine map after the similarity (anisotropic-scale attack).
        seed: seeds the point subsampling, so results are reproducible.

    Returns:
        ``Registration``; ``.V`` are all n suspect vertices in the original's frame.

    Raises:
        MeshError: when either mesh has no area or too few vertices to register.
    """
    Vs = np.asarray(V_suspect, dtype=np.float64)
    Fs = np.asarray(F_suspect, dtype=np.int64)
    Vo = np.asarray(V_original, dtype=np.float64)
    Fo = np.asarray(F_original, dtype=np.int64)
    for name, V, F in (("suspect", Vs, Fs), ("original", Vo, Fo)):
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
            raise MeshError(f"{name} mesh must be (n,3) vertices and non-empty (t,3) faces")
        if not np.isfinite(V).all():
            raise MeshError(f"{name} mesh has non-finite coordinates")
    rng = np.random.default_rng(seed)
    if referenced_mask(Fs, len(Vs)).sum() < 4:
        raise MeshError("suspect mesh has too few vertices to register")
    if same_faces(Fo, F_suspect=Fs, n_original=len(Vo), n_suspect=len(Vs)):
        ref = referenced_mask(Fo, len(Vo))
        diag = float(np.linalg.norm(Vo[ref].max(0) - Vo[ref].min(0)))
        s, R, t, affine, rms, inl = _register_paired(Vs, Vo, ref, diag, allow_affine)
    else:
        target = make_target(Vo, Fo)
        s, R, t, affine, rms, inl = register_icp(Vs, Fs, Vo, Fo, target, allow_affine, rng)
    reg = Registration(
        V=Vs, scale=float(s), rotation=R, translation=t, affine=affine, rms=rms,
        inlier_fraction=inl,
    )
    reg.V = reg.transform(Vs)
    return reg
