"""Welding of coincident vertices: one graph vertex per position, one displacement per copy.

glTF, FBX and many OBJ/PLY exporters store a vertex once per (position, UV, normal)
combination, so every texture seam or hard edge splits it into copies that share a
position. Left as they are, the copies cut the triangle graph open along the seams: the
partition, the Laplacian spectra and the detector see false boundaries, and displacing
the copies independently opens cracks in the surface.

``weld`` merges the copies into one vertex, ``scatter`` gives every copy the welded
vertex's new position, and ``embed_welded`` / ``verify_welded`` wrap ``meshmark.embed`` /
``meshmark.verify`` with both, so that marking a seam-split mesh opens no crack.

Which vertices are "coincident"
-------------------------------
By default (``tol=0``) two vertices are one when their coordinates are **equal as
numbers** (bitwise equal after mapping −0.0 to +0.0). Exporters write each copy of a
seam vertex from the same float, so the copies are bit-identical in the file; an exact
test then merges all of them and nothing else. A distance tolerance is offered
(``tol`` > 0, relative to the bounding-box diagonal, e.g. 1e-9) for files whose copies
were rounded differently, but it is not the default: a tolerance is not transitive (a
chain of points each within tol of the next merges into one vertex), and it merges
vertices that are meant to be distinct (touching parts, zipped clothing, the two rims
of a deliberate crack), which changes the surface's topology.

Only referenced vertices are welded; an unreferenced vertex keeps its own index and
position even when it shares a position with a used one.

Welded faces
------------
``F_welded = rep[F]``, with two kinds of faces removed because they would corrupt the
welded graph, not because they are wrong in the file: faces that become degenerate (two
corners welded together) and faces that repeat an earlier face's vertex set (double-sided
geometry exported as two layers; their opposite normals would cancel in the vertex
normals). The removal is deterministic, so verification welds the original identically.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .errors import MeshError
from .mesh import bbox_diagonal, referenced_mask, validate_mesh

__all__ = ["WeldInfo", "embed_welded", "scatter", "verify_welded", "weld", "weld_info",
           "welded_pair", "welded_suspect"]

#: Name of the key's ``extra`` entry that records how the original was welded.
KEY_EXTRA = "welded"


@dataclass(frozen=True)
class WeldInfo:
    """What ``weld`` did: counts and the tolerance used (recorded in the key)."""

    tolerance: float          # relative to the bbox diagonal; 0 = exact equality
    vertices: int             # m, before welding
    welded_vertices: int      # n, after
    faces: int                # t, before
    welded_faces: int         # faces kept after welding

    def to_dict(self) -> dict[str, Any]:
        return {"tolerance": self.tolerance, "vertices": self.vertices,
                "welded_vertices": self.welded_vertices, "faces": self.faces,
                "welded_faces": self.welded_faces}


def _groups_exact(V: np.ndarray) -> np.ndarray:
    """(m,) group id per vertex, equal ids ⇔ equal coordinates (−0.0 == +0.0)."""
    W = np.ascontiguousarray(V + 0.0)  # + 0.0 maps −0.0 to +0.0
    rows = W.view(np.dtype((np.void, W.dtype.itemsize * 3))).ravel()
    _, inverse = np.unique(rows, return_inverse=True)
    return inverse.ravel()


def _groups_tolerance(V: np.ndarray, radius: float) -> np.ndarray:
    """(m,) group id: connected components of the 'closer than radius' graph."""
    pairs = cKDTree(V).query_pairs(radius, output_type="ndarray")
    m = len(V)
    if len(pairs) == 0:
        return np.arange(m)
    G = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    return connected_components(G, directed=False)[1]


def weld(V: np.ndarray, F: np.ndarray, *, tol: float = 0.0
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge coincident vertices.

    Args:
        V: (m, 3) float64 positions; F: (t, 3) int64 triangles.
        tol: 0 (default) = merge vertices with equal coordinates; > 0 = merge vertices
            closer than ``tol`` × bounding-box diagonal (transitively).

    Returns:
        ``(V_welded (n, 3), F_welded (t', 3), rep (m,))``: rep[i] is the welded index of
        original vertex i; welded vertices are numbered in the order of their first copy,
        and V_welded[rep[i]] == V[i] for the first copy (exactly, with tol = 0, for all).
        Faces that become degenerate or repeat an earlier face's vertex set are dropped.
    """
    V, F = validate_mesh(V, F)
    if not (np.isfinite(tol) and tol >= 0.0):
        raise MeshError(f"weld tolerance must be a number >= 0, got {tol}")
    used = referenced_mask(F, len(V))
    groups = np.arange(len(V))
    if tol == 0.0:
        g = _groups_exact(V[used])
    else:
        g = _groups_tolerance(V[used], tol * bbox_diagonal(V, used))
    # only referenced vertices are welded: an unreferenced vertex stays where it is and
    # is never moved by a twin that happens to share its position (SPEC §5)
    groups[used] = len(V) + g
    # renumber the groups in the order of their first member (deterministic, and keeps
    # the welded mesh's vertex order close to the file's)
    _, groups = np.unique(groups, return_inverse=True)
    groups = groups.ravel()
    n_groups = int(groups.max()) + 1
    first = np.full(n_groups, len(V), dtype=np.int64)
    np.minimum.at(first, groups, np.arange(len(V)))
    order = np.argsort(first, kind="stable")
    new_id = np.empty(n_groups, dtype=np.int64)
    new_id[order] = np.arange(n_groups)
    rep = new_id[groups]
    V_welded = V[first[order]]
    return V_welded, _welded_faces(F, rep), rep


def weld_info(V: np.ndarray, F: np.ndarray, V_welded: np.ndarray, F_welded: np.ndarray,
              tol: float = 0.0) -> WeldInfo:
    """The record of a weld (what ``embed_welded`` stores in ``key.extra['welded']``)."""
    return WeldInfo(float(tol), int(len(V)), int(len(V_welded)), int(len(F)),
                    int(len(F_welded)))


def scatter(V_welded_new: np.ndarray, rep: np.ndarray, *, V: np.ndarray | None = None,
            V_welded: np.ndarray | None = None) -> np.ndarray:
    """(m, 3) new positions of every original vertex from the welded mesh's.

    Without ``V``: every copy gets the welded vertex's new position, V_welded_new[rep]
    (with an exact weld the copies coincided, so they still coincide exactly: no crack).
    With ``V`` (m, 3) and ``V_welded`` (n, 3): every copy gets the welded vertex's
    displacement, V + (V_welded_new − V_welded)[rep] — for a tolerance weld, whose copies
    were only nearly equal, so that each keeps its own small offset.
    """
    V_welded_new = np.asarray(V_welded_new, dtype=np.float64)
    rep = np.asarray(rep, dtype=np.int64)
    if rep.ndim != 1 or (len(rep) and (rep.min() < 0 or rep.max() >= len(V_welded_new))):
        raise MeshError("scatter: the welding map does not match the welded vertices")
    if V is None:
        return V_welded_new[rep]
    if V_welded is None or np.shape(V_welded) != V_welded_new.shape or len(V) != len(rep):
        raise MeshError("scatter: V and V_welded must match the welding map")
    return np.asarray(V, dtype=np.float64) + (V_welded_new - np.asarray(V_welded))[rep]


def embed_welded(V: np.ndarray, F: np.ndarray, *, tol: float = 0.0, **embed_kwargs: Any):
    """``meshmark.embed`` on the welded mesh, scattered back to every copy.

    Args:
        V: (m, 3) float64, F: (t, 3) int64 — the mesh as stored (seams split).
        tol: welding tolerance (see ``weld``).
        **embed_kwargs: passed to ``meshmark.embed`` (seed, bits, message, strength, ...).

    Returns:
        ``(V_w (m, 3), key)``. The key's fingerprint, labels and checksums belong to the
        welded mesh; ``key.extra['welded']`` records the weld, so ``verify_welded`` can
        check that it welds the original the same way.
    """
    from .watermark import embed

    V, F = validate_mesh(V, F)
    Vw, Fw, rep = weld(V, F, tol=tol)
    Vw_new, key = embed(Vw, Fw, **embed_kwargs)
    key.extra = {**key.extra, KEY_EXTRA: weld_info(V, F, Vw, Fw, tol).to_dict()}
    # the copies of one position are bit-identical before (exact weld), so scattering
    # the welded result keeps them bit-identical after; untouched vertices keep their
    # exact input values (embed leaves unreferenced vertices alone)
    if tol == 0.0:
        return scatter(Vw_new, rep), key
    return scatter(Vw_new, rep, V=V, V_welded=Vw), key


def welded_suspect(V_suspect: np.ndarray, F_suspect: np.ndarray, F_original: np.ndarray,
                   rep: np.ndarray, n_welded: int, tol: float = 0.0
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The suspect as a welded mesh, comparable with the welded original.

    Same connectivity as the (split) original — the file was only moved, noised,
    smoothed, ...: the original's welding map is applied and each welded vertex is the
    mean of its copies (an attack that moved copies apart, like per-vertex noise, is
    averaged rather than read from one copy). Otherwise the suspect is welded on its own
    (``weld``); registration takes it from there.
    """
    Vs = np.asarray(V_suspect, dtype=np.float64)
    Fs = np.asarray(F_suspect)
    if Fs.shape == F_original.shape and np.array_equal(Fs, F_original) and len(Vs) == len(rep):
        sums = np.zeros((n_welded, 3))
        np.add.at(sums, rep, Vs)
        counts = np.bincount(rep, minlength=n_welded).astype(np.float64)
        Vw = sums / np.maximum(counts, 1.0)[:, None]
        Fw = _welded_faces(F_original, rep)
        return Vw, Fw
    Vw, Fw, _ = weld(Vs, Fs, tol=tol)
    return Vw, Fw


def _welded_faces(F: np.ndarray, rep: np.ndarray) -> np.ndarray:
    """``rep[F]`` with the same face filtering as ``weld``."""
    Fw = rep[np.asarray(F, dtype=np.int64)]
    proper = (Fw[:, 0] != Fw[:, 1]) & (Fw[:, 1] != Fw[:, 2]) & (Fw[:, 0] != Fw[:, 2])
    _, first_face = np.unique(np.sort(Fw, axis=1), axis=0, return_index=True)
    unique_face = np.zeros(len(Fw), dtype=bool)
    unique_face[first_face] = True
    return Fw[proper & unique_face]


def welded_pair(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
                F_suspect: np.ndarray, key: Any
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The welded original and suspect a key made by ``embed_welded`` is verified on.

    The original is welded exactly as at embedding (same tolerance, from the key; the
    weld is deterministic) and checked against the key's record (``KeyMismatchError``);
    the suspect is welded with ``welded_suspect``. Returns ``(V0 (n, 3), F0 (u, 3),
    Vs (p, 3), Fs (q, 3))`` — what ``meshmark.verify`` and the report are given.
    """
    from .errors import KeyMismatchError

    rec = (key.extra or {}).get(KEY_EXTRA)
    tol = float(rec.get("tolerance", 0.0)) if isinstance(rec, dict) else 0.0
    V0, F0 = validate_mesh(V_original, F_original)
    Vw, Fw, rep = weld(V0, F0, tol=tol)
    if isinstance(rec, dict) and (rec.get("vertices") != len(V0)
                                  or rec.get("welded_vertices") != len(Vw)):
        raise KeyMismatchError(
            f"the key was made for a welded mesh of {rec.get('vertices')} → "
            f"{rec.get('welded_vertices')} vertices, the original gives {len(V0)} → "
            f"{len(Vw)}: wrong original or wrong key"
        )
    Vs, Fs = validate_mesh(V_suspect, F_suspect)
    Vs_w, Fs_w = welded_suspect(Vs, Fs, F0, rep, len(Vw), tol)
    return Vw, Fw, Vs_w, Fs_w


def verify_welded(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
                  F_suspect: np.ndarray, key: Any, **verify_kwargs: Any):
    """``meshmark.verify`` of a key made by ``embed_welded``, on ``welded_pair``'s meshes.

    Returns the ``VerifyResult`` of the welded meshes.
    """
    from .verification import verify

    return verify(*welded_pair(V_original, F_original, V_suspect, F_suspect, key), key,
                  **verify_kwargs)
