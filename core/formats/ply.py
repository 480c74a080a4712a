"""Stanford PLY: ASCII and binary (little/big endian), ``face`` and ``tristrips`` elements."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MeshError
from .common import (
    BinaryPlyLayout,
    LoadedMesh,
    TextLayout,
    fail,
    to_float,
    to_int,
    triangulate,
)

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass
class _PlyProp:
    name: str
    dtype: str  # numpy code without byte order ("f4")
    count_dtype: str | None = None  # set for list properties


@dataclass
class _PlyElement:
    name: str
    count: int
    props: list[_PlyProp] = field(default_factory=list)

    @property
    def has_list(self) -> bool:
        return any(p.count_dtype for p in self.props)


def _parse_ply_header(raw: bytes, path: Path) -> tuple[str, list[_PlyElement], int]:
    """Return (format, elements, byte offset of the body)."""
    if not raw.startswith(b"ply"):
        raise fail(path, "not a PLY file (no 'ply' magic)")
    end = re.search(rb"end_header[ \t]*\r?\n", raw)
    if end is None:
        raise fail(path, "PLY header has no end_header (truncated?)")
    fmt = None
    elements: list[_PlyElement] = []
    for line in raw[:end.start()].decode("latin-1").splitlines()[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elements.append(_PlyElement(tok[1], int(tok[2])))
            elif tok[0] == "property" and tok[1] == "list":
                elements[-1].props.append(
                    _PlyProp(tok[4], _PLY_TYPES[tok[3]], _PLY_TYPES[tok[2]]))
            elif tok[0] == "property":
                elements[-1].props.append(_PlyProp(tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise ValueError(line)
        except (IndexError, KeyError, ValueError):
            raise fail(path, f"bad PLY header line {line!r}") from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise fail(path, f"unknown PLY format {fmt!r}")
    return fmt, elements, end.end()


def _scalar_dtype(el: _PlyElement, order: str) -> np.dtype:
    return np.dtype([(p.name, order + p.dtype) for p in el.props])


def _read_binary_element(raw: bytes, pos: int, el: _PlyElement, order: str, path: Path
                         ) -> tuple[dict[str, object], int]:
    """Read one binary element starting at byte ``pos``.

    Returns ({property name: array for scalars, (counts, flat) for lists}, new pos).
    """
    if not el.has_list:
        dt = _scalar_dtype(el, order)
        need = dt.itemsize * el.count
        if pos + need > len(raw):
            raise fail(path, f"PLY element '{el.name}' needs {need} bytes, only "
                              f"{len(raw) - pos} left (truncated?)")
        arr = np.frombuffer(raw, dtype=dt, count=el.count, offset=pos)
        return {p.name: arr[p.name] for p in el.props}, pos + need
    # Fast path: every list has the length of the first record's list -> fixed stride.
    first_lens = []
    q = pos
    try:
        for p in el.props:
            if p.count_dtype:
                n = int(np.frombuffer(raw, order + p.count_dtype, 1, q)[0])
                first_lens.append(n)
                q += np.dtype(p.count_dtype).itemsize + n * np.dtype(p.dtype).itemsize
            else:
                q += np.dtype(p.dtype).itemsize
    except ValueError:
        raise fail(path, f"PLY element '{el.name}' is cut short (truncated?)") from None
    fields, it = [], iter(first_lens)
    for p in el.props:
        if p.count_dtype:
            fields.append((p.name + "#n", order + p.count_dtype))
            fields.append((p.name, order + p.dtype, (next(it),)))
        else:
            fields.append((p.name, order + p.dtype))
    dt = np.dtype(fields)
    if el.count > 0 and pos + dt.itemsize * el.count <= len(raw):
        arr = np.frombuffer(raw, dtype=dt, count=el.count, offset=pos)
        if all(np.all(arr[p.name + "#n"] == n) for p, n in
               zip([p for p in el.props if p.count_dtype], first_lens, strict=True)):
            out: dict[str, object] = {}
            for p in el.props:
                if p.count_dtype:
                    vals = arr[p.name].reshape(el.count, -1)
                    out[p.name] = (arr[p.name + "#n"].astype(np.int64), vals.reshape(-1))
                else:
                    out[p.name] = arr[p.name]
            return out, pos + dt.itemsize * el.count
    # Slow path: variable-length lists, walk the records.
    cols: dict[str, list] = {p.name: [] for p in el.props}
    lens: dict[str, list] = {p.name: [] for p in el.props if p.count_dtype}
    try:
        for _ in range(el.count):
            for p in el.props:
                if p.count_dtype:
                    n = int(np.frombuffer(raw, order + p.count_dtype, 1, pos)[0])
                    pos += np.dtype(p.count_dtype).itemsize
                    cols[p.name].append(np.frombuffer(raw, order + p.dtype, n, pos))
                    lens[p.name].append(n)
                    pos += n * np.dtype(p.dtype).itemsize
                else:
                    cols[p.name].append(np.frombuffer(raw, order + p.dtype, 1, pos)[0])
                    pos += np.dtype(p.dtype).itemsize
    except ValueError:
        raise fail(path, f"PLY element '{el.name}' is cut short (truncated?)") from None
    out = {}
    for p in el.props:
        if p.count_dtype:
            flat = np.concatenate(cols[p.name]) if cols[p.name] else np.zeros(0, p.dtype)
            out[p.name] = (np.asarray(lens[p.name], dtype=np.int64), flat)
        else:
            out[p.name] = np.asarray(cols[p.name])
    return out, pos


def _read_ascii_element(lines: list[bytes], line_ids: list[int], el: _PlyElement, path: Path
                        ) -> dict[str, object]:
    """Parse the ASCII records of one element, one record per line."""
    if len(line_ids) < el.count:
        raise fail(path, f"PLY element '{el.name}' declares {el.count} records, the file "
                          f"holds {len(line_ids)} (truncated?)")
    toks = [lines[i].split() for i in line_ids]
    n_props = len(el.props)
    if not el.has_list:
        if any(len(t) < n_props for t in toks):
            k = next(j for j, t in enumerate(toks) if len(t) < n_props)
            raise fail(path, f"PLY '{el.name}' record {k + 1} (line {line_ids[k] + 1}) "
                              f"has fewer than {n_props} values (truncated?)")
        table = np.array([t[:n_props] for t in toks], dtype=np.bytes_).reshape(-1, n_props)
        out: dict[str, object] = {}
        for j, p in enumerate(el.props):
            try:
                out[p.name] = table[:, j].astype(np.float64 if p.dtype[0] == "f" else np.int64)
            except ValueError as exc:
                raise fail(path, f"bad value in PLY '{el.name}.{p.name}': {exc}") from None
        return out
    cols: dict[str, list] = {p.name: [] for p in el.props}
    lens: dict[str, list] = {p.name: [] for p in el.props if p.count_dtype}
    for k, t in enumerate(toks):
        j = 0
        try:
            for p in el.props:
                if p.count_dtype:
                    n = int(t[j])
                    if j + 1 + n > len(t):
                        raise IndexError
                    cols[p.name].extend(t[j + 1:j + 1 + n])
                    lens[p.name].append(n)
                    j += 1 + n
                else:
                    cols[p.name].append(t[j])
                    j += 1
        except (IndexError, ValueError):
            raise fail(path, f"PLY '{el.name}' record {k + 1} (line {line_ids[k] + 1}) is "
                              "malformed (truncated?)") from None
    out = {}
    for p in el.props:
        if p.count_dtype:
            out[p.name] = (np.asarray(lens[p.name], dtype=np.int64),
                           to_int(cols[p.name], path, f"bad PLY '{el.name}' index"))
        else:
            out[p.name] = to_float(cols[p.name], path, f"bad PLY '{el.name}' value")
    return out


def _decode_tristrips(flat: np.ndarray) -> np.ndarray:
    """Triangles (t, 3) of triangle strips separated by -1, alternating winding.

    Triangle i of a strip is (s[i], s[i+1], s[i+2]) for even i and (s[i+1], s[i], s[i+2])
    for odd i; degenerate triangles (a repeated index, used to join strips) are dropped.
    """
    a = np.asarray(flat, dtype=np.int64)
    if a.size < 3:
        return np.zeros((0, 3), dtype=np.int64)
    sep = a < 0
    strip_id = np.cumsum(sep)  # strip number of each position (separators start a new one)
    first = np.concatenate(([0], np.flatnonzero(sep) + 1))  # first position of each strip
    i = np.arange(a.size - 2)
    valid = ~(sep[i] | sep[i + 1] | sep[i + 2])
    i = i[valid]
    local = i - first[strip_id[i]]
    odd = (local % 2) == 1
    t0 = np.where(odd, a[i + 1], a[i])
    t1 = np.where(odd, a[i], a[i + 1])
    tri = np.stack([t0, t1, a[i + 2]], axis=1)
    nondeg = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return tri[nondeg]


def _faces_from_ply(data: dict[str, dict[str, object]], elements: list[_PlyElement],
                    path: Path) -> tuple[np.ndarray, int]:
    tris, n_records = [], 0
    for el in elements:
        if el.name not in ("face", "tristrips"):
            continue
        lst = [p for p in el.props if p.count_dtype and p.name in ("vertex_indices",
                                                                  "vertex_index")]
        if not lst:
            raise fail(path, f"PLY element '{el.name}' has no vertex_indices list")
        counts, flat = data[el.name][lst[0].name]
        flat = np.asarray(flat, dtype=np.int64)
        if el.name == "face":
            tris.append(triangulate(counts, flat, path))
            n_records += el.count
        else:
            t = _decode_tristrips(flat)
            tris.append(t)
            n_records += t.shape[0]
    F = np.concatenate(tris) if tris else np.zeros((0, 3), dtype=np.int64)
    return F, n_records


def read(raw: bytes, path: Path) -> LoadedMesh:
    fmt, elements, body = _parse_ply_header(raw, path)
    vel = next((e for e in elements if e.name == "vertex"), None)
    if vel is None:
        raise fail(path, "PLY file has no 'vertex' element")
    if not all(any(p.name == c and not p.count_dtype for p in vel.props) for c in "xyz"):
        raise fail(path, "PLY 'vertex' element lacks scalar x, y, z properties")
    data: dict[str, dict[str, object]] = {}
    layout: TextLayout | BinaryPlyLayout | None = None
    coord_dtype = np.dtype(next(p.dtype for p in vel.props if p.name == "x"))
    if fmt == "ascii":
        lines = raw.split(b"\n")
        first_line = raw.count(b"\n", 0, body)
        ids = [i for i in range(first_line, len(lines)) if lines[i].strip()]
        k = 0
        for el in elements:
            data[el.name] = _read_ascii_element(lines, ids[k:k + el.count], el, path)
            if el is vel and not el.has_list:
                names = [p.name for p in el.props]
                cx = names.index("x")
                if names[cx:cx + 3] == ["x", "y", "z"]:
                    layout = TextLayout(np.asarray(ids[k:k + el.count], dtype=np.int64), cx)
            k += el.count
        coord_dtype = np.dtype(np.float64)  # text: the written digits are the data
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = body
        for el in elements:
            start = pos
            data[el.name], pos = _read_binary_element(raw, pos, el, order, path)
            if el is vel and not el.has_list:
                layout = BinaryPlyLayout(start, _scalar_dtype(el, order), el.count)
    v = data["vertex"]
    V = np.stack([np.asarray(v[c], dtype=np.float64) for c in "xyz"], axis=1)
    F, n_records = _faces_from_ply(data, elements, path)
    return LoadedMesh(V, F, path, "ply", coord_dtype, n_records, raw, layout)




def to_bytes(V: np.ndarray, F: np.ndarray) -> bytes:
    if V.shape[0] >= 2**31:
        raise MeshError("too many vertices for a PLY int32 index")
    header = ("ply\nformat binary_little_endian 1.0\ncomment meshmark\n"
              f"element vertex {len(V)}\nproperty double x\nproperty double y\n"
              f"property double z\nelement face {len(F)}\n"
              "property list uchar int vertex_indices\nend_header\n").encode("ascii")
    faces = np.empty(len(F), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = F
    return header + V.astype("<f8").tobytes() + faces.tobytes()




def patch_binary(raw: bytes, layout: BinaryPlyLayout, V_new: np.ndarray,
                      out: Path) -> bytes:
    buf = bytearray(raw)
    arr = np.frombuffer(buf, dtype=layout.dtype, count=layout.count, offset=layout.offset)
    for j, c in enumerate("xyz"):
        dt = layout.dtype.fields[c][0]
        if dt.kind != "f":
            raise MeshError(f"cannot write {out}: the PLY stores '{c}' as {dt}, not a float")
        col = V_new[:, j].astype(dt)
        if not np.isfinite(col).all():
            raise MeshError(f"cannot write {out}: coordinates overflow the file's {dt} type")
        arr[c] = col
    return bytes(buf)


