"""What every mesh format of ``meshmark.formats`` shares: the loaded-mesh record, the
token parsers (numpy, correctly rounded), fan triangulation, and the checks that turn a
bad file into one line naming it."""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MeshError


@dataclass(frozen=True)
class TextLayout:
    """Where the vertex records sit in a text file.

    ``line_index`` (m,) int64: index of each vertex record's line in ``raw.split(b"\\n")``;
    ``first_col``: token index of the x coordinate on that line (y and z follow it).
    """

    line_index: np.ndarray
    first_col: int


@dataclass(frozen=True)
class BinaryPlyLayout:
    """Where the vertex element sits in a binary PLY: byte offset, record dtype, count."""

    offset: int
    dtype: np.dtype
    count: int


@dataclass
class LoadedMesh:
    """A mesh read from a file, with what is needed to write it back.

    Attributes:
        V: (m, 3) float64 vertex positions, one row per vertex record of the file, in order.
        F: (t, 3) int64 triangles (0-based); polygons are fan-triangulated.
        path: the file that was read.
        ext: lower-case extension without the dot (``"obj"``, ``"ply"``, ...).
        coord_dtype: dtype the file stores coordinates in (float64 for text formats,
            float32 for most binary PLY and for STL).
        n_face_records: number of face records in the file before triangulation
            (a PLY ``tristrips`` element counts its triangles).
        raw: the file's bytes (kept only for formats that ``save_mesh_like`` patches).
    """

    V: np.ndarray
    F: np.ndarray
    path: Path
    ext: str
    coord_dtype: np.dtype = field(default_factory=lambda: np.dtype(np.float64))
    n_face_records: int = 0
    raw: bytes | None = field(default=None, repr=False)
    layout: TextLayout | BinaryPlyLayout | None = field(default=None, repr=False)

    @property
    def patchable(self) -> bool:
        """True when ``save_mesh_like`` to the same format patches the original bytes."""
        return self.raw is not None and self.layout is not None


class Unsupported(Exception):
    """Raised by a native reader for a variant it leaves to the fallback reader (binary
    OFF goes to pymeshlab on the MeshLab side)."""


def fail(path: Path, reason: str) -> MeshError:
    return MeshError(f"cannot read mesh {path}: {reason}")


def ext_of(path: Path) -> str:
    return path.suffix.lower().lstrip(".")


def to_float(tokens: list[bytes], path: Path, what: str) -> np.ndarray:
    """Parse byte tokens as float64 (correctly rounded, like Python's float())."""
    try:
        return np.array(tokens, dtype=np.bytes_).astype(np.float64)
    except ValueError as exc:
        raise fail(path, f"{what}: {exc}") from None


def to_int(tokens: list[bytes], path: Path, what: str) -> np.ndarray:
    if not tokens:
        return np.zeros(0, dtype=np.int64)
    try:
        return np.array(tokens, dtype=np.bytes_).astype(np.int64)
    except ValueError as exc:
        raise fail(path, f"{what}: {exc}") from None


def triangulate(counts: np.ndarray, flat: np.ndarray, path: Path) -> np.ndarray:
    """Fan-triangulate polygons given as (counts (P,), flat indices (sum counts,)) -> (t, 3)."""
    counts = np.asarray(counts, dtype=np.int64)
    if counts.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if np.any(counts < 3):
        bad = int(np.flatnonzero(counts < 3)[0])
        hint = " (truncated?)" if bad == counts.size - 1 else ""
        c = int(counts[bad])
        raise fail(path, f"face {bad + 1} lists only {c} {'vertex' if c == 1 else 'vertices'}"
                          f" (a face needs at least 3){hint}")
    if np.all(counts == 3):
        return flat.reshape(-1, 3).astype(np.int64, copy=False)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    ntri = counts - 2
    s = np.repeat(starts, ntri)
    tri_before = np.concatenate(([0], np.cumsum(ntri)[:-1]))
    k = np.arange(int(ntri.sum())) - np.repeat(tri_before, ntri) + 1
    return np.stack([flat[s], flat[s + k], flat[s + k + 1]], axis=1).astype(np.int64)


def check_mesh(V: np.ndarray, F: np.ndarray, path: Path) -> None:
    """Raise MeshError for NaN/inf coordinates, no faces or face indices out of range."""
    finite = np.isfinite(V).all(axis=1)
    if not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        raise fail(
            path,
            f"vertex {bad + 1} has a non-finite coordinate {V[bad].tolist()} "
            f"({int((~finite).sum())} such {'vertex' if (~finite).sum() == 1 else 'vertices'})",
        )
    if F.shape[0] == 0:
        raise fail(path, "it has no faces (a point cloud or polyline cannot be watermarked)")
    bad_mask = (F < 0) | (F >= V.shape[0])
    if bad_mask.any():
        bad = int(np.flatnonzero(bad_mask.any(axis=1))[0])
        raise fail(
            path,
            f"triangle {bad + 1} refers to vertex index {int(F[bad][bad_mask[bad]][0])}, "
            f"outside 0..{V.shape[0] - 1} (0-based; the file has {V.shape[0]} vertices)",
        )


def parse_floats(lines: list[bytes], cols: tuple[int, int, int], path: Path, what: str
                  ) -> np.ndarray:
    """(n, 3) float64 from tokens ``cols`` of each line (text after '#' ignored).

    Fast path: ``np.loadtxt`` (C parser, correctly rounded like float()); it is used only
    when it returns exactly one row per line, otherwise lines are split one by one so a
    short record is reported with its number.
    """
    if not lines:
        return np.zeros((0, 3), dtype=np.float64)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            arr = np.loadtxt(lines, usecols=cols, dtype=np.float64, comments="#", ndmin=2)
        if arr.shape == (len(lines), 3):
            return arr
    except ValueError:
        pass
    toks = []
    need = max(cols) + 1
    for k, line in enumerate(lines):
        t = strip_comment(line).split()
        if len(t) < need:
            raise fail(path, f"{what} {k + 1} has fewer than 3 coordinates (truncated?)")
        toks.extend(t[c] for c in cols)
    return to_float(toks, path, f"bad {what} coordinate").reshape(-1, 3)


def parse_ints(block: bytes, expected: int, path: Path, what: str) -> np.ndarray:
    """All whitespace-separated integers of ``block``; exactly ``expected`` of them."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        try:
            flat = np.fromstring(block, dtype=np.int64, sep=" ")
        except (DeprecationWarning, ValueError):
            flat = None
    if flat is None or flat.size != expected:
        flat = to_int(block.split(), path, what)  # names the offending token
        if flat.size != expected:
            raise fail(path, f"{what}: expected {expected} indices, found {flat.size}")
    return flat


def strip_comment(line: bytes) -> bytes:
    return line.split(b"#", 1)[0] if b"#" in line else line


def check_arrays(V: np.ndarray, F: np.ndarray, out: Path) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"cannot write {out}: vertices must be (m, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
        raise MeshError(f"cannot write {out}: faces must be (t, 3) integers, got "
                        f"{F.shape} {F.dtype}")
    if not np.isfinite(V).all():
        raise MeshError(f"cannot write {out}: vertex coordinates contain NaN or inf")
    if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
        raise MeshError(f"cannot write {out}: face indices out of range 0..{V.shape[0] - 1}")
    return V, F.astype(np.int64, copy=False)


def fmt_vertices(V: np.ndarray, prefix: str) -> str:
    return "".join(f"{prefix}{x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())


def coord_pattern(first_col: int) -> re.Pattern[bytes]:
    skip = rb"(?:\S+[ \t]+)" * first_col
    return re.compile(rb"^([ \t]*" + skip + rb")(\S+)([ \t]+)(\S+)([ \t]+)(\S+)")


def patch_text(raw: bytes, layout: TextLayout, V_new: np.ndarray, out: Path) -> bytes:
    lines = raw.split(b"\n")
    pat = coord_pattern(layout.first_col)
    for i, (x, y, z) in zip(layout.line_index.tolist(), V_new.tolist(), strict=True):
        line = lines[i]
        m = pat.match(line)
        if m is None:  # pragma: no cover - the loader matched these very lines
            raise MeshError(f"cannot write {out}: vertex line {i + 1} no longer parses")
        lines[i] = b"".join((m.group(1), repr(x).encode(), m.group(3), repr(y).encode(),
                             m.group(5), repr(z).encode(), line[m.end():]))
    return b"\n".join(lines)
