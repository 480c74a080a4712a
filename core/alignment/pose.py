"""Undo a pose change when the vertex correspondence is known (same connectivity).

A suspect that kept the original's connectivity (noise, smoothing, quantization, a
similarity or the paper's anisotropic scale + rotation) needs no ICP: the transform is
fitted in closed form on corresponding vertices, and applied only when it explains the
suspect clearly better than doing nothing, so an unmoved suspect comes back bit-exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

# A fitted transform is used only when it lowers the RMS residual by more than this
# fraction: the watermark itself is noise to the fit and must not count as a pose.
MIN_GAIN = 0.01


def umeyama(X: np.ndarray, Y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising Σ‖s R xᵢ + t − yᵢ‖² over X, Y (n, 3) (Umeyama 1991)."""
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    U, S, Vt = np.linalg.svd(Yc.T @ Xc / len(X))
    d = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        d[-1] = -1.0
    R = U @ np.diag(d) @ Vt
    var_x = (Xc**2).sum() / len(X)
    s = float((S * d).sum() / var_x) if var_x > 0 else 1.0
    return s, R, my - s * R @ mx


def same_faces(F_original: np.ndarray, *, F_suspect: np.ndarray, n_original: int,
               n_suspect: int) -> bool:
    """True when the suspect has exactly the original's faces and vertex count, so that
    suspect vertex i is original vertex i (only positions were attacked). The one test
    of this every alignment step uses."""
    return (n_suspect == n_original and F_suspect.shape == F_original.shape
            and np.array_equal(F_suspect, F_original))


@dataclass(frozen=True)
class PoseFit:
    """A pose fitted on corresponding vertices, original → suspect (row vectors).

    identity: suspect ≈ x; similarity: suspect ≈ s R x + t; affine: suspect ≈ x A + t.
    ``rms`` is the fit's RMS residual over the fitted vertices, in suspect units.
    """

    kind: str
    rms: float
    scale: float = 1.0
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    affine: np.ndarray | None = None

    def to_original(self, V_suspect: np.ndarray) -> np.ndarray:
        """(n, 3) suspect positions mapped back into the original's frame."""
        if self.kind == "identity":
            return V_suspect.copy()
        if self.kind == "similarity":
            # suspect ≈ s R x + t  →  x ≈ Rᵀ (y − t) / s
            return (V_suspect - self.translation) @ self.rotation / self.scale
        return (V_suspect - self.translation) @ np.linalg.inv(self.affine)

    def inverse(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray | None]:
        """The map suspect → original as (s, R, t, A or None) with x = y Mᵀ + t, M = A or
        s R (the convention of ``registration.Registration``)."""
        if self.kind == "identity":
            return 1.0, np.eye(3), np.zeros(3), None
        if self.kind == "similarity":
            R = self.rotation.T
            return 1.0 / self.scale, R, -(R @ self.translation) / self.scale, None
        inv = np.linalg.inv(self.affine)
        A = inv.T
        U, _, Vt = np.linalg.svd(A)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        return float(np.cbrt(abs(np.linalg.det(A)))), U @ D @ Vt, -self.translation @ inv, A


def fit_pose(V_original: np.ndarray, mask: np.ndarray, *, V_suspect: np.ndarray,
             allow_affine: bool = True) -> PoseFit:
    """Identity, similarity or affine, fitted on the vertices ``mask`` (m,) of
    V_original and V_suspect (m, 3) (same vertex order): the simplest one whose residual
    is within ``MIN_GAIN`` of the best (the watermark is noise to the fit)."""
    X, Y = V_original[mask], V_suspect[mask]
    rms_id = float(np.sqrt(((Y - X) ** 2).sum(axis=1).mean()))
    s, R, t = umeyama(X, Y)
    sim = PoseFit("similarity", 0.0, s, R, t)
    rms_sim = float(np.sqrt(((sim.to_original(Y) - X) ** 2).sum(axis=1).mean()))
    rms_aff = np.inf
    if allow_affine:
        # least squares on homogeneous coordinates: suspect ≈ x A + t
        H = np.hstack([X, np.ones((len(X), 1))])
        M, *_ = np.linalg.lstsq(H, Y, rcond=None)
        A, ta = M[:3], M[3]
        if abs(np.linalg.det(A)) > 1e-12:
            aff = PoseFit("affine", 0.0, translation=ta, affine=A)
            rms_aff = float(np.sqrt(((aff.to_original(Y) - X) ** 2).sum(axis=1).mean()))
        else:
            rms_aff = rms_sim
    best = min(rms_id, rms_sim, rms_aff)
    if rms_id <= best * (1 + MIN_GAIN) + 1e-300:
        return PoseFit("identity", rms_id)
    if rms_sim <= best * (1 + MIN_GAIN):
        return PoseFit("similarity", rms_sim, s, R, t)
    return PoseFit("affine", rms_aff, translation=ta, affine=A)


def undo_pose(V_original: np.ndarray, mask: np.ndarray, *, V_suspect: np.ndarray
              ) -> tuple[np.ndarray, dict[str, Any]]:
    """Map a suspect with the original's vertex order back into the original's frame.

    V_original, V_suspect: (m, 3); mask: (m,) vertices to fit on (referenced ones).
    Returns (V_hat (m, 3), info) for the pose of :func:`fit_pose`.
    """
    pose = fit_pose(V_original, mask, V_suspect=V_suspect)
    info: dict[str, Any] = {"method": "correspondence", "transform": pose.kind}
    if pose.kind == "similarity":
        info["scale"] = pose.scale
    info["rms"] = pose.rms
    return pose.to_original(V_suspect), info
