"""Synthetic test meshes: a model of many separate parts at very different scales.

Game and CAD assets are often dozens of disconnected parts (bolts next to a hull) whose
edge lengths differ by orders of magnitude; ``multipart_mesh`` builds one such model in
code so that tests and benchmarks need no file.
"""

from __future__ import annotations

import numpy as np


def random_patch(points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A disk-like open patch of unit radius with irregular connectivity.

    Delaunay triangulation of ``points`` random points in the unit disk, lifted onto a
    random bump (z up to 0.3). Irregular on purpose: the Laplacian spectrum of a regular
    part (an icosphere, a grid) is full of repeated eigenvalues, which the band skips,
    so such parts would carry no mark at all. Returns (V (n, 3), F (t, 3) int64).
    """
    from scipy.spatial import Delaunay

    r = np.sqrt(rng.uniform(0.0, 1.0, points))
    a = rng.uniform(0.0, 2.0 * np.pi, points)
    xy = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    F = Delaunay(xy).simplices.astype(np.int64)
    c = rng.normal(size=3)
    z = 0.3 * np.exp(-((xy[:, 0] - 0.3 * c[0]) ** 2 + (xy[:, 1] - 0.3 * c[1]) ** 2)) * np.sign(c[2])
    return np.column_stack([xy, z]), F


def multipart_mesh(parts: int = 50, *, smallest: float = 1e-3, largest: float = 1.0,
                   points: tuple[int, int] = (30, 60), seed: int = 0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``parts`` separate patches with radii log-spaced in [smallest, largest].

    Each part is a ``random_patch`` of a random vertex count in ``points``, randomly
    rotated, placed side by side along x without overlap (a CAD-like assembly: bolts
    next to a hull, edge lengths differing by ~1000x). Returns (V (m, 3) float64,
    F (t, 3) int64); units: the largest part's radius is ``largest``.
    """
    rng = np.random.default_rng(seed)
    radii = np.geomspace(smallest, largest, parts)
    rng.shuffle(radii)
    Vs, Fs, x, base = [], [], 0.0, 0
    for r in radii:
        P, T = random_patch(int(rng.integers(points[0], points[1] + 1)), rng)
        Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        x += r
        Vs.append(r * P @ Q.T + np.array([x, 0.0, 0.0]))
        x += r * 1.2
        Fs.append(T + base)
        base += len(P)
    return np.vstack(Vs), np.vstack(Fs)
