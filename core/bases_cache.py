"""The original's band bases, kept on disk so that a repeat verify skips its eigen-solves.

Verify needs, of the original, the band basis of every sub-mesh (``SpectralFrame``):
computing them is most of an unattacked verify's time (docs/BENCHMARKS.md). They depend
on the original's geometry and on the key (its partition, band and scheme) only, so they
are computed once — at registration (``meshmark registry register``) — and stored beside
the original (:meth:`meshmark.registry.Registry.bases_path`, named by the original's and
the key's SHA-256). ``verify(..., bases=read_bases(path))`` then costs registration,
remeshing and projection only.

Disk: Σ_p n_p·r_p float64 — about 8·band·patch_size bytes per vertex of the original
(≈ 400 B at the defaults: 14 MB for a 36k-vertex model), plus the eigenvalues. The file is
an uncompressed ``.npz`` (no pickles). Trust: a cache is never believed blindly —
``verify`` recomputes every sub-mesh's band checksum from the cached vectors and the
original, compares them with the key's, and solves afresh when they disagree, so a
stale, truncated or damaged file costs time, never a different verdict.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .key import Key
from .mesh import MeshInfo, validate_mesh
from .schemes import get_scheme
from .spectral import BandBasis
from .watermark import Progress, check_original

#: Version of the file layout; a file of another version is ignored (recomputed).
FORMAT = 1


def write_bases(path: str | os.PathLike, bases: Sequence[BandBasis], *,
                key_digest: str) -> None:
    """Write ``bases`` (one per sub-mesh, in order) to ``path`` as an uncompressed npz.

    key_digest: the key's ``digest`` field, stored so that a file is never read for
    another key. The caller makes the write atomic (``meshmark.files.FileSet``).
    """
    cols = np.array([b.B.shape[1] for b in bases], dtype=np.int64)
    rows = np.array([b.B.shape[0] for b in bases], dtype=np.int64)
    # the memory order is kept too: BLAS may round a product of a C- and an F-ordered
    # copy of the same matrix differently, and a cached verify must match bit for bit
    fortran = np.array([b.B.flags.f_contiguous and not b.B.flags.c_contiguous
                        for b in bases], dtype=bool)
    flat = [b.B.ravel(order="F" if f else "C") for b, f in zip(bases, fortran, strict=True)]
    with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a name
        np.savez(
            f, format=np.int64(FORMAT), key_digest=np.array(key_digest), rows=rows,
            cols=cols, fortran=fortran,
            vectors=np.concatenate(flat) if flat else np.zeros(0),
            eigenvalues=np.concatenate([b.eigenvalues for b in bases]) if bases
            else np.zeros(0),
            positions=np.concatenate([b.positions for b in bases]).astype(np.int64)
            if bases else np.zeros(0, dtype=np.int64),
        )


def read_bases(path: str | os.PathLike, *, key_digest: str) -> list[BandBasis] | None:
    """The cached bases at ``path``, or None when there is no usable cache.

    None (never an error) when the file is missing, unreadable, of another format
    version or key, or its arrays do not fit together — the caller then solves. Whether
    they fit the original is checked by ``verify`` (sub-mesh sizes, band checksums
    against the key's).
    """
    p = Path(path)
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            if int(z["format"]) != FORMAT or str(z["key_digest"]) != key_digest:
                return None
            rows, cols, fortran = z["rows"], z["cols"], z["fortran"]
            if (rows.ndim != 1 or cols.shape != rows.shape or fortran.shape != rows.shape
                    or fortran.dtype != bool or (rows < 0).any() or (cols < 0).any()
                    or (cols > rows).any()):
                return None
            vectors, values, positions = z["vectors"], z["eigenvalues"], z["positions"]
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError):
        return None
    if (vectors.dtype != np.float64 or len(vectors) != int((rows * cols).sum())
            or len(values) != int(cols.sum()) or len(positions) != len(values)
            or not np.isfinite(vectors).all() or not np.isfinite(values).all()):
        return None
    bases, at, at_col = [], 0, 0
    for n, r, f in zip(rows.tolist(), cols.tolist(), fortran.tolist(), strict=True):
        B = vectors[at:at + n * r].reshape(n, r, order="F" if f else "C")
        bases.append(BandBasis(B, values[at_col:at_col + r].astype(np.float64),
                               positions[at_col:at_col + r].astype(np.int64)))
        at, at_col = at + n * r, at_col + r
    return bases


def original_bases(V0: np.ndarray, F0: np.ndarray, key: Key, *, jobs: int | None = None,
                   progress: Progress | None = None) -> list[BandBasis]:
    """Solve the original's band bases for ``key`` (what verify needs; to be cached).

    V0 (m, 3), F0 (t, 3): the original the key was made for (KeyMismatchError if not).
    """
    from .verification import original_frame  # verification reads caches; no cycle

    V0, F0 = validate_mesh(V0, F0)
    info = MeshInfo(V0, F0)
    check_original(V0, F0, key, info=info)
    frame = original_frame(V0, F0, key, get_scheme(key.scheme), info=info, jobs=jobs,
                           progress=progress)
    return frame.bases
