"""Per-sub-mesh Laplacian spectra, canonicalised so that two machines agree on them.

The combinatorial Laplacian depends on connectivity only, but its eigenvectors are
defined up to sign, and up to a rotation inside an eigenspace of a repeated eigenvalue.
Embedding and verification may run on different LAPACK builds (Blender's numpy vs a
command line), so SPEC §2 asks for:

* signs fixed from the original geometry: the coefficient of largest magnitude among
  bᵀx, bᵀy, bᵀz is made positive;
* directions of repeated (or nearly repeated) eigenvalues kept out of the band, as well
  as the null space (one constant vector per connected piece of the sub-mesh);
* a short checksum of the band projection, stored in the key, so that a basis that still
  differs is a clear error rather than a silently wrong answer.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from .parallel import ordered_map, single_blas_thread, solve_workers
from .partition import local_components, local_laplacian

# Relative eigenvalue gap (to the Gershgorin bound 2·max degree) below which two
# eigenvalues count as repeated. Eigenvector error grows like eps·‖L‖/gap, so 1e-6 keeps
# band vectors reproducible to ~1e-10 across LAPACK builds.
REPEATED_GAP = 1e-6


@dataclass(frozen=True)
class BandBasis:
    """The band of one sub-mesh.

    B: (n, r) orthonormal eigenvectors of the sub-mesh Laplacian (columns), signs canonical.
    eigenvalues: (r,) ascending.
    positions: (r,) index of each band vector in the full ascending spectrum.
    """

    B: np.ndarray
    eigenvalues: np.ndarray
    positions: np.ndarray


# Extra eigenpairs computed past the band, so that the repeated-eigenvalue test of the
# band's last vectors sees their upper neighbours (the last pair computed is never
# usable) with one pair to spare. A repeated eigenvalue inside the band then makes the
# band short and ``band_basis`` solves again for twice as many pairs — the same band.
# 2 rather than 8: the back-transformation costs per vector asked for, and 59 instead of
# 53 pairs made the bunny's solves 7 % slower (18.5 against 17.2 ms per sub-mesh).
SUBSET_MARGIN = 2


def null_space_size(L: np.ndarray) -> int:
    """Number of zero eigenvalues of a graph Laplacian = its connected pieces."""
    # sparse input: csgraph converts a dense matrix through slow masked arrays
    return int(connected_components(scipy.sparse.csr_matrix(L), directed=False)[0])


def usable_spectrum(eigenvalues: np.ndarray, L: np.ndarray, partial: bool = False, *,
                    null: int | None = None) -> np.ndarray:
    """(len(eigenvalues),) bool: eigenpairs that may carry a watermark.

    False for the null space (as many as the sub-mesh has connected pieces) and for
    any eigenvalue closer than ``REPEATED_GAP`` (relative) to a neighbour. ``partial``:
    the eigenvalues are only the lowest part of the spectrum, so the last one, whose
    upper neighbour is unknown, is not usable either. null: the null-space size when
    already known (else counted from L).
    """
    ok = np.ones(len(eigenvalues), dtype=bool)
    ok[: null_space_size(L) if null is None else null] = False
    scale = max(2.0 * float(np.max(np.diag(L))), 1.0)
    gaps = np.diff(eigenvalues) < REPEATED_GAP * scale
    ok[1:][gaps] = False
    ok[:-1][gaps] = False
    if partial and len(ok):
        ok[-1] = False
    return ok


def canonical_signs(B: np.ndarray, V_local: np.ndarray) -> np.ndarray:
    """Flip columns of B (n, r) so that the largest-magnitude entry of bᵀV (3,) is positive.

    V_local: (n, 3) original positions of the sub-mesh.
    """
    proj = B.T @ (V_local - V_local.mean(axis=0))
    pick = np.abs(proj).argmax(axis=1)
    sign = np.sign(proj[np.arange(len(proj)), pick])
    sign[sign == 0] = 1.0
    return B * sign


# Which LAPACK path computes a sub-mesh's eigenpairs: "auto" (partial solve when the band
# needs at most PARTIAL_MAX_FRACTION of the spectrum, else the full one), "partial"
# (scipy ``eigh(subset_by_index=…, driver="evr")``) or "full" (numpy ``eigh``). Module
# level so that a test can force either solver through embed and verify.
SOLVER = "auto"
# Above this fraction of the spectrum the partial solver has to back-transform nearly
# every vector and loses its edge over the full one (dsyevr's cost grows with the count
# of vectors asked for), and the full-spectrum baselines need everything anyway.
PARTIAL_MAX_FRACTION = 0.5


@cache
def _dsyevr() -> Callable[..., None] | None:
    """LAPACK dsyevr from ``scipy.linalg.cython_lapack``, callable without the GIL.

    scipy.linalg.eigh holds the GIL for the whole LAPACK call (measured: a thread waiting
    for the GIL was held up for the full 150–500 ms of each 500×500 solve, whereas numpy's
    eigh releases it), so a thread pool of scipy solves runs one solve at a time. The same
    routine of the same library, called through ctypes (which drops the GIL during a
    foreign call), runs side by side. cython_lapack is scipy's public C-level LAPACK
    (the capsule holds a plain C function with LP64 ``int``). None when unavailable: the
    partial solve then goes through scipy.linalg.eigh (same routine, GIL held).
    """
    try:
        from scipy.linalg import cython_lapack

        capsule = cython_lapack.__pyx_capi__["dsyevr"]
        get_name = ctypes.pythonapi["PyCapsule_GetName"]  # [] makes private copies
        get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        get_pointer = ctypes.pythonapi["PyCapsule_GetPointer"]
        get_pointer.restype = ctypes.c_void_p
        get_pointer.argtypes = [ctypes.py_object, ctypes.c_char_p]
        address = get_pointer(capsule, get_name(capsule))
    except (ImportError, KeyError, AttributeError, TypeError, ValueError):
        return None
    if not address:
        return None
    return ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * 21))(address)


def _partial_evr(L: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` lowest eigenpairs of symmetric L (n, n) by dsyevr, range 'I'.

    Returns (eigenvalues (count,), vectors (n, count) Fortran-ordered). The arguments are
    those of ``scipy.linalg.eigh(L, subset_by_index=[0, count − 1], driver="evr")``
    (lower triangle, abstol 0, optimal workspace from a query), so both give the same
    numbers; ``tests/test_speed_paths.py`` compares them.
    """
    fn = _dsyevr()
    if fn is None:
        return scipy.linalg.eigh(L, subset_by_index=[0, count - 1], driver="evr",
                                 check_finite=False)
    n = len(L)
    a = np.array(L, dtype=np.float64, order="F")  # dsyevr overwrites its input
    w = np.empty(n)
    z = np.empty((n, count), order="F")
    isuppz = np.empty(2 * count, dtype=np.intc)
    c_int, ref = ctypes.c_int, ctypes.byref
    jobz, rng, uplo = ctypes.c_char(b"V"), ctypes.c_char(b"I"), ctypes.c_char(b"L")
    n_, il, iu, m, info = c_int(n), c_int(1), c_int(count), c_int(0), c_int(0)
    vl, vu, abstol = ctypes.c_double(0.0), ctypes.c_double(0.0), ctypes.c_double(0.0)

    def call(work: np.ndarray, lwork: int, iwork: np.ndarray, liwork: int) -> None:
        fn(ref(jobz), ref(rng), ref(uplo), ref(n_), a.ctypes.data, ref(n_), ref(vl),
           ref(vu), ref(il), ref(iu), ref(abstol), ref(m), w.ctypes.data, z.ctypes.data,
           ref(n_), isuppz.ctypes.data, work.ctypes.data, ref(c_int(lwork)),
           iwork.ctypes.data, ref(c_int(liwork)), ref(info))

    work, iwork = np.empty(1), np.empty(1, dtype=np.intc)
    call(work, -1, iwork, -1)  # workspace query
    lwork, liwork = max(int(work[0]), 26 * n, 1), max(int(iwork[0]), 10 * n, 1)
    call(np.empty(lwork), lwork, np.empty(liwork, dtype=np.intc), liwork)
    if info.value != 0 or m.value != count:
        raise np.linalg.LinAlgError(f"dsyevr failed (info {info.value}, {m.value} of "
                                    f"{count} eigenpairs)")
    return w[:count].copy(), z


def lowest_eigenpairs(L: np.ndarray, count: int, solver: str | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The ``count`` lowest eigenpairs of symmetric L (n, n), ascending.

    Returns (eigenvalues (c,), vectors (n, c)) with c = min(count, n). The partial path
    (LAPACK dsyevr through scipy) skips the back-transformation of the vectors not asked
    for; it was given up once because its OpenBLAS spin-waited under load (1–2.4 s instead
    of 21 ms per 500×500 solve): callers now hold the BLAS to one thread per solve
    (``parallel.single_blas_thread``), which removes the spinning, not the solver.
    """
    n = len(L)
    count = min(count, n)
    solver = SOLVER if solver is None else solver
    if solver not in ("auto", "partial", "full"):
        raise ValueError(f"unknown eigen-solver {solver!r}")
    partial = solver == "partial" or (solver == "auto" and count <= PARTIAL_MAX_FRACTION * n)
    if not partial or count >= n:
        lam, B = np.linalg.eigh(L)
        return lam[:count], B[:, :count]
    return _partial_evr(L, count)


def band_basis(L: np.ndarray, V_local: np.ndarray, start: int, count: int | None,
               solver: str | None = None, *, null: int | None = None) -> BandBasis:
    """Band of a sub-mesh: ``count`` usable eigenvectors from the ``start``-th usable one.

    L: (n, n) combinatorial Laplacian; V_local: (n, 3) original positions (for signs).
    count=None takes every usable eigenvector from ``start`` on (the full-spectrum
    baselines: a full solve). solver: see ``SOLVER`` (None = the module's setting).
    null: the sub-mesh's connected pieces when known (``partition.local_components``).
    """
    n = len(L)
    if null is None:
        null = null_space_size(L)
    # The band is chosen among the lowest `want` pairs only (the last of them never
    # qualifies: its upper gap is not looked at), so that the choice does not depend on
    # how much of the spectrum a solver returned: the partial and the full solve pick the
    # same positions, and a re-solve with more pairs is made only when the band is short.
    want = n if count is None else min(n, start + count + null + SUBSET_MARGIN)
    while True:
        eigenvalues, vectors = lowest_eigenpairs(L, want, "full" if count is None else solver)
        partial = want < n
        positions = np.flatnonzero(usable_spectrum(eigenvalues, L, partial, null=null))[start:]
        if count is None or len(positions) >= count or not partial:
            break
        want = min(n, 2 * want)  # many repeated eigenvalues here: look further up
    if count is not None:
        positions = positions[:count]
    B = canonical_signs(vectors[:, positions], V_local)
    return BandBasis(B=B, eigenvalues=eigenvalues[positions], positions=positions)


def band_size_bound(n: int, start: int, count: int | None) -> int | None:
    """Upper bound of a sub-mesh's band size before solving (None: not known beforehand).

    ``band_basis`` returns exactly this many vectors unless repeated eigenvalues leave too
    few usable ones; at least one eigenvalue (the constant vector's) is never usable.
    """
    if count is None:
        return None
    return max(0, min(count, n - 1 - start))


def submesh_bands(V: np.ndarray, vertices: Sequence[np.ndarray], edges: Sequence[np.ndarray],
                  start: int, counts: Sequence[int | None], *, jobs: int | None = None,
                  progress: Callable[[int, int], None] | None = None
                  ) -> Iterator[tuple[BandBasis, float]]:
    """Yield (band basis, band checksum) of every sub-mesh, in sub-mesh order.

    V: (m, 3) original positions; vertices[p] (n_p,) and edges[p] (e_p, 2): global vertex
    indices of sub-mesh p and of its inner edges; counts[p]: its band size (None = to the
    top of the spectrum). The solves run on ``jobs`` threads (None = all cores), each on
    one BLAS thread; at most 2·jobs bases are held ahead of the consumer, so a consumer
    that drops each basis after use keeps O(jobs · n_p²) memory. The BLAS limit holds
    while the iteration runs and is restored when it ends or is closed.
    progress(done, total) is called from the consumer's thread.
    """
    P = len(vertices)
    workers = solve_workers(jobs)

    def one(p: int) -> tuple[BandBasis, float]:
        L = local_laplacian(vertices[p], edges[p])
        V_local = V[vertices[p]]
        basis = band_basis(L, V_local, start, counts[p],
                           null=local_components(vertices[p], edges[p]))
        return basis, band_checksum(basis, V_local)

    with single_blas_thread():
        for p, item in enumerate(ordered_map(one, P, workers)):
            if progress is not None:
                progress(p + 1, P)
            yield item


def band_checksum(basis: BandBasis, V_local: np.ndarray) -> float:
    """A sign- and rotation-sensitive summary of the band projection of the original.

    Σ_i w_i Σ_j (bᵢᵀV)_j / Σ|bᵢᵀV| with fixed generic weights w_i; a flipped or rotated
    band vector changes it by O(1/r), far above float noise.
    """
    C = basis.B.T @ (V_local - V_local.mean(axis=0))
    if C.size == 0:
        return 0.0
    i = np.arange(len(C))
    w = np.cos(1.0 + 2.39996323 * i)  # golden-angle weights: generic, never periodic
    total = float(np.abs(C).sum())
    return float((w @ C.sum(axis=1)) / total) if total > 0 else 0.0
