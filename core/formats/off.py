"""Object File Format (OFF, ASCII; the binary variant is left to the fallback reader)."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from .common import (
    LoadedMesh,
    TextLayout,
    Unsupported,
    fail,
    fmt_vertices,
    parse_floats,
    strip_comment,
    to_int,
    triangulate,
)

_OFF_HEADER = re.compile(rb"^(ST)?(C)?(N)?(4)?(n)?OFF$")


def _is_content(line: bytes) -> bool:
    s = line.lstrip()
    return bool(s) and not s.startswith(b"#")


def _take_records(lines: list[bytes], start: int, n: int) -> tuple[list[int], int]:
    """Indices of the next ``n`` content lines from ``start`` (fast when there are no
    blank or comment lines in between), and the index after the last one."""
    cand = list(range(start, min(start + n, len(lines))))
    if len(cand) == n and all(map(_is_content, (lines[i] for i in cand))):
        return cand, start + n
    out, i = [], start
    while len(out) < n and i < len(lines):
        if _is_content(lines[i]):
            out.append(i)
        i += 1
    return out, i


def read(raw: bytes, path: Path) -> LoadedMesh:
    lines = raw.split(b"\n")
    header, pos = _take_records(lines, 0, 1)
    if not header:
        raise fail(path, "no OFF header")
    head = strip_comment(lines[header[0]]).split()
    m = _OFF_HEADER.match(head[0]) if head else None
    if m is None:
        raise fail(path, f"not an OFF file (first line {lines[header[0]][:40]!r})")
    if m.group(4) or m.group(5):
        raise fail(path, "only 3-D OFF files are supported (4OFF/nOFF found)")
    if head[1:2] == [b"BINARY"]:
        raise Unsupported()
    rest = head[1:]
    if len(rest) < 2:
        counts_line, pos = _take_records(lines, pos, 1)
        if not counts_line:
            raise fail(path, "OFF header has no vertex/face counts")
        rest = strip_comment(lines[counts_line[0]]).split()
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise fail(path, f"bad OFF counts line {b' '.join(rest)[:40]!r}") from None
    if nv < 0 or nf < 0:
        raise fail(path, "negative OFF counts")
    vlines, pos = _take_records(lines, pos, nv)
    flines, pos = _take_records(lines, pos, nf)
    if len(vlines) < nv or len(flines) < nf:
        raise fail(path, f"header declares {nv} vertices and {nf} faces, the file holds "
                          f"{len(vlines)} vertex and {len(flines)} face records (truncated?)")
    V = parse_floats([lines[i] for i in vlines], (0, 1, 2), path, "vertex record")

    fl = [strip_comment(lines[i]) for i in flines]
    flat = None
    if nf:
        with warnings.catch_warnings():
            warnings.simplefilter("error", DeprecationWarning)
            try:
                all_ints = np.fromstring(b" ".join(fl), dtype=np.int64, sep=" ")
            except (DeprecationWarning, ValueError):
                all_ints = np.zeros(0, dtype=np.int64)
        if all_ints.size == 4 * nf and np.all(all_ints[::4] == 3):  # all plain triangles
            counts = np.full(nf, 3, dtype=np.int64)
            flat = all_ints.reshape(nf, 4)[:, 1:].reshape(-1)
    if flat is None:
        ftoks = [ln.split() for ln in fl]
        counts = to_int([t[0] for t in ftoks], path, "bad face vertex count")
        short = [j for j, (t, n) in enumerate(zip(ftoks, counts.tolist(), strict=True))
                 if len(t) < n + 1]
        if short:
            k = short[0]
            raise fail(path, f"face record {k + 1} (line {flines[k] + 1}) lists fewer "
                              "indices than its count (truncated?)")
        flat = to_int([x for t, n in zip(ftoks, counts.tolist(), strict=True)
                        for x in t[1:n + 1]], path, "bad face index")
    F = triangulate(counts, flat, path)
    layout = TextLayout(np.asarray(vlines, dtype=np.int64), first_col=0)
    return LoadedMesh(V, F, path, "off", np.dtype(np.float64), nf, raw, layout)


# --------------------------------------------------------------------------- PLY



def to_bytes(V: np.ndarray, F: np.ndarray) -> bytes:
    faces = "".join(f"3 {a} {b} {c}\n" for a, b, c in F.tolist())
    return (f"OFF\n{len(V)} {len(F)} 0\n" + fmt_vertices(V, "") + faces).encode("ascii")


