"""glTF 2.0 at the byte level: the GLB container, buffer URIs, side files, component types.

The checks that come before any array is allocated live here: the GLB header and chunk
lengths (pygltflib slices the container without bounds checks, so it is parsed here
first), file sizes (``MAX_FILE_BYTES``), URIs that must stay inside the file's folder,
base64 data URIs, and the conversion of positions to and from a POSITION accessor's
stored component type (float32, or the integer grids of KHR_mesh_quantization).
Everything raises a one-line ``MeshError`` naming the file.
"""

from __future__ import annotations

import base64
import binascii
import json
import re
import stat
import struct
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MeshError

#: Largest .gltf/.glb (and each side file) read, in bytes. A cap, not a format limit:
#: one copy of the file plus float64 arrays must fit in memory.
MAX_FILE_BYTES = 2 * 1024 ** 3
#: Deepest node hierarchy followed (a hostile file may nest, or cycle, without end).
MAX_NODE_DEPTH = 256

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
COMPONENT = {5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
             5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4")}
N_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9,
                "MAT4": 16}
# normalised integer → float (glTF 2.0 §3.11, "Animations"/"KHR_mesh_quantization")
NORM_SCALE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
UNSUPPORTED_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed meshes",
    "EXT_meshopt_compression": "meshopt-compressed buffers",
    "KHR_meshopt_compression": "meshopt-compressed buffers",
}
DATA_URI = re.compile(r"^data:([\w/.+-]*)(;[\w=.+-]+)*;base64,", re.ASCII)

PrimId = tuple[int, int]


def fail(path: Path, reason: str) -> MeshError:
    """The one-line error of an unreadable glTF file (it names the file)."""
    return MeshError(f"cannot read glTF {path}: {reason}")


# --------------------------------------------------------------------------- checks


def nonneg_int(value: Any, path: Path, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise fail(path, f"{what} must be a non-negative integer, got {value!r}")
    return value


def check_file(path: Path) -> int:
    """Size of a regular file that may be read; MeshError otherwise (FIFOs, devices...)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise fail(path, "file does not exist") from None
    except OSError as exc:
        raise fail(path, exc.strerror or str(exc)) from None
    if stat.S_ISDIR(st.st_mode):
        raise fail(path, "it is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise fail(path, "not a regular file (FIFO, device or socket)")
    if st.st_size > MAX_FILE_BYTES:
        raise fail(path, f"the file has {st.st_size} bytes, more than the limit of "
                          f"{MAX_FILE_BYTES} (meshmark.formats.gltf_container.MAX_FILE_BYTES)")
    if st.st_size == 0:
        raise fail(path, "file is empty")
    return st.st_size


def side_path(folder: Path, uri: str, path: Path) -> Path:
    """The file a relative URI names, refusing anything that leaves ``folder``."""
    if "://" in uri or uri.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", uri) \
            or re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", uri):
        raise fail(path, f"external URI {uri[:80]!r} is absolute or has a scheme; only "
                          "paths relative to the file's folder are read")
    rel = urllib.parse.unquote(uri)
    if "\x00" in rel or Path(rel).is_absolute():
        raise fail(path, f"external URI {uri[:80]!r} is not a relative path")
    base = folder.resolve()
    target = (base / rel).resolve()
    if not target.is_relative_to(base):
        raise fail(path, f"external URI {uri[:80]!r} leaves the file's folder")
    return target


def read_side_file(folder: Path, uri: str, path: Path) -> bytes:
    target = side_path(folder, uri, path)
    try:
        check_file(target)
    except MeshError as exc:
        raise fail(path, f"external buffer {uri[:80]!r}: {exc}") from None
    return target.read_bytes()


def decode_data_uri(uri: str, path: Path, what: str) -> bytes:
    m = DATA_URI.match(uri)
    if m is None:
        raise fail(path, f"{what}: only base64 data URIs are supported")
    body = uri[m.end():]
    if len(body) * 3 // 4 > MAX_FILE_BYTES:
        raise fail(path, f"{what}: data URI larger than the size limit")
    try:
        return base64.b64decode(body, validate=True)
    except (binascii.Error, ValueError):
        raise fail(path, f"{what}: the data URI is not valid base64") from None


def parse_glb(raw: bytes, path: Path) -> tuple[bytes, bytes | None, list[tuple[int, bytes]]]:
    """(JSON chunk, BIN chunk or None, other chunks) of a GLB, every length checked."""
    if len(raw) < 20:
        raise fail(path, "too short for a GLB file")
    magic, version, length = raw[:4], *struct.unpack_from("<II", raw, 4)
    if magic != GLB_MAGIC:
        raise fail(path, "not a GLB file (bad magic; a .gltf text file named .glb?)")
    if version != 2:
        raise fail(path, f"GLB version {version} is not supported (glTF 2.0 only)")
    if length != len(raw):
        raise fail(path, f"the GLB header says {length} bytes, the file has {len(raw)} "
                          "(truncated or padded file)")
    pos = 12
    chunks: list[tuple[int, bytes]] = []
    while pos < length:
        if pos + 8 > length:
            raise fail(path, "truncated GLB chunk header")
        clen, ctype = struct.unpack_from("<II", raw, pos)
        pos += 8
        if pos + clen > length:
            raise fail(path, f"GLB chunk of {clen} bytes runs past the end of the file")
        chunks.append((ctype, raw[pos:pos + clen]))
        pos += clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise fail(path, "the first GLB chunk is not JSON")
    bin_chunk = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == CHUNK_BIN else None
    others = [c for i, c in enumerate(chunks) if i > (1 if bin_chunk is not None else 0)]
    return chunks[0][1], bin_chunk, others


# --------------------------------------------------------------------------- stored values


def encode(values: np.ndarray, acc: dict[str, Any], where: str) -> np.ndarray:
    """Positions (n, 3) float64 → the accessor's stored component type."""
    ctype = acc["componentType"]
    dt = COMPONENT[ctype]
    if ctype == 5126:
        out = values.astype(dt)
        if not np.all(np.isfinite(out)):
            raise MeshError(f"{where}: positions overflow float32")
        return out
    # KHR_mesh_quantization: round to the integer grid the file uses
    scaled = values * NORM_SCALE[ctype] if acc.get("normalized") else values
    q = np.rint(scaled)
    info = np.iinfo(dt)
    if q.min() < info.min or q.max() > info.max:
        raise MeshError(f"{where}: new positions leave the range of the file's quantised "
                        f"{dt.name} positions")
    return q.astype(dt)


def decoded(stored: np.ndarray, acc: dict[str, Any]) -> np.ndarray:
    vals = stored.astype(np.float64)
    if acc.get("normalized") and acc["componentType"] in NORM_SCALE:
        vals = np.maximum(vals / NORM_SCALE[acc["componentType"]], -1.0)
    return vals


def json_number(x: float) -> int | float:
    return int(x) if float(x).is_integer() and abs(x) < 2 ** 53 else float(x)



def glb_bytes(doc: dict[str, Any], bin_chunk: bytes | None,
               others: list[tuple[int, bytes]]) -> bytes:
    js = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    js += b" " * (-len(js) % 4)  # the JSON chunk is padded with spaces (glTF §4.4.3.1)
    parts = [struct.pack("<II", len(js), CHUNK_JSON), js]
    if bin_chunk is not None:
        b = bytes(bin_chunk) + b"\0" * (-len(bin_chunk) % 4)
        parts += [struct.pack("<II", len(b), CHUNK_BIN), b]
    for ctype, data in others:
        parts += [struct.pack("<II", len(data), ctype), data]
    body = b"".join(parts)
    return GLB_MAGIC + struct.pack("<II", 2, 12 + len(body)) + body

