"""Wavefront OBJ: ``v`` and ``f`` records are read; ``vt``, ``vn``, ``l``, ``p`` and
everything else are kept byte for byte on writing."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .common import (
    LoadedMesh,
    TextLayout,
    fail,
    fmt_vertices,
    parse_floats,
    parse_ints,
    strip_comment,
    triangulate,
)

_OBJ_SLASH = re.compile(rb"/\S*")
_OBJ_COUNT_COMMENT = re.compile(rb"(?m)^#[ \t]*(Vertices|Faces)[ \t]*:[ \t]*(\d+)[ \t]*\r?$")


def _obj_classify(lines: list[bytes]) -> tuple[list[int], list[int]]:
    """Indices of the 'v' and 'f' lines (leading blanks allowed)."""
    vkeys, fkeys = (b"v ", b"v\t"), (b"f ", b"f\t")
    vidx = [i for i, ln in enumerate(lines) if ln[:2] in vkeys]
    fidx = [i for i, ln in enumerate(lines) if ln[:2] in fkeys]
    indented = [i for i, ln in enumerate(lines) if ln[:1] in (b" ", b"\t")]
    if indented:
        extra_v = [i for i in indented if lines[i].lstrip()[:2] in vkeys]
        extra_f = [i for i in indented if lines[i].lstrip()[:2] in fkeys]
        vidx = sorted(vidx + extra_v)
        fidx = sorted(fidx + extra_f)
    return vidx, fidx


def read(raw: bytes, path: Path) -> LoadedMesh:
    lines = raw.split(b"\n")
    vidx, fidx = _obj_classify(lines)
    if not vidx:
        raise fail(path, "no vertex records ('v x y z' lines) found")
    V = parse_floats([lines[i] for i in vidx], (1, 2, 3), path, "vertex record")

    flines = [strip_comment(lines[i]) for i in fidx]
    counts = np.fromiter((len(ln.split()) - 1 for ln in flines), dtype=np.int64,
                         count=len(flines))
    block = b" ".join(flines)
    if b"/" in block:
        block = _OBJ_SLASH.sub(b"", block)
    flat = parse_ints(block.replace(b"f", b" "), int(counts.sum()), path, "bad face index")
    if np.any(flat == 0):
        raise fail(path, "face index 0 (OBJ indices start at 1)")
    neg = flat < 0
    idx = flat - 1
    if neg.any():  # relative index: -1 is the last vertex defined before the face line
        nv_before = np.repeat(np.searchsorted(np.asarray(vidx), np.asarray(fidx)), counts)
        idx = np.where(neg, nv_before + flat, idx)
    F = triangulate(counts, idx, path)

    # MeshLab (and some other exporters) write "# Vertices: N" / "# Faces: M": a file cut
    # short in its face block is otherwise undetectable.
    declared = {k.decode(): int(v) for k, v in _OBJ_COUNT_COMMENT.findall(raw[:4096])}
    if "Vertices" in declared and declared["Vertices"] != V.shape[0]:
        raise fail(path, f"header comment declares {declared['Vertices']} vertices but the "
                          f"file has {V.shape[0]} (truncated?)")
    if "Faces" in declared and declared["Faces"] != len(flines):
        raise fail(path, f"header comment declares {declared['Faces']} faces but the file "
                          f"has {len(flines)} (truncated?)")
    layout = TextLayout(np.asarray(vidx, dtype=np.int64), first_col=1)
    return LoadedMesh(V, F, path, "obj", np.dtype(np.float64), len(flines), raw, layout)




def to_bytes(V: np.ndarray, F: np.ndarray) -> bytes:
    faces = "".join(f"f {a} {b} {c}\n" for a, b, c in (F + 1).tolist())
    return (f"# meshmark\n# Vertices: {len(V)}\n# Faces: {len(F)}\n"
            + fmt_vertices(V, "v ") + faces).encode("ascii")


