"""glTF 2.0 (``.gltf``, ``.glb``) in and out, for marking and verifying real assets.

Reading (``read_gltf``) lists every mesh primitive of the file with its vertex positions
``V`` (m, 3) float64 **in the mesh's local frame** (node transforms are *not* applied:
that is the frame the POSITION accessor stores, so marked positions can be written back
where they came from, and a mesh instanced by several nodes is one mesh) and its
triangles ``F`` (t, 3) int64. ``load_gltf_mesh`` is the other view, for verifying a
suspect: all primitives of the default scene concatenated with their node transforms
applied (world frame); the suspect is registered onto the original anyway.

Writing (``write_gltf_like``) rewrites only the bytes of the POSITION accessors that get
new positions, and those accessors' ``min``/``max`` (glTF requires them). The JSON is
re-serialised from the parsed document with only those two fields changed, so every
other field — materials, UVs, normals, textures, node transforms, other meshes,
animations, ``extensions``/``extras``, unknown keys — is value-equal, and every buffer
byte outside the rewritten positions is byte-equal (the GLB binary chunk keeps its
length and layout; a GLB's unknown chunks are kept). Output container = input container
(.glb → .glb, .gltf → .gltf); see ``docs/FORMATS.md`` for the .gltf side files.

Supported: primitives of mode TRIANGLES (4), TRIANGLE_STRIP (5) and TRIANGLE_FAN (6),
indexed or not; accessors of every component type (float, and the integer types of
KHR_mesh_quantization, normalised or not), any byteStride, sparse accessors (read; a
sparse POSITION accessor is not written back); buffers in the GLB binary chunk, in data
URIs, or in files beside the .gltf. Refused with a one-line ``MeshError``: Draco or
meshopt compression, points/lines, URIs that are absolute, have a scheme or leave the
file's folder, files larger than ``MAX_FILE_BYTES``, and any accessor, view or buffer
whose declared sizes do not fit (checked before anything is allocated).

pygltflib provides the document model (``GLTF2``); the GLB container (12-byte header,
chunks) is checked here first because pygltflib slices it without bounds checks.
"""

from __future__ import annotations

import base64
import binascii
import json
import os
import re
import secrets
import stat
import struct
import tempfile
import urllib.parse
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import KeyFormatError, MeshError, MeshmarkError, PayloadError

__all__ = [
    "MAX_FILE_BYTES",
    "GltfPrimitive",
    "GltfScene",
    "embed_gltf",
    "gltf_key_paths",
    "load_gltf_mesh",
    "mesh_labels",
    "read_gltf",
    "verify_gltf",
    "write_gltf_like",
]

#: Largest .gltf/.glb (and each side file) read, in bytes. A cap, not a format limit:
#: one copy of the file plus float64 arrays must fit in memory.
MAX_FILE_BYTES = 2 * 1024 ** 3
#: Deepest node hierarchy followed (a hostile file may nest, or cycle, without end).
MAX_NODE_DEPTH = 256

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_COMPONENT = {5120: np.dtype("<i1"), 5121: np.dtype("<u1"), 5122: np.dtype("<i2"),
              5123: np.dtype("<u2"), 5125: np.dtype("<u4"), 5126: np.dtype("<f4")}
_N_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9,
                 "MAT4": 16}
# normalised integer → float (glTF 2.0 §3.11, "Animations"/"KHR_mesh_quantization")
_NORM_SCALE = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_UNSUPPORTED_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed meshes",
    "EXT_meshopt_compression": "meshopt-compressed buffers",
    "KHR_meshopt_compression": "meshopt-compressed buffers",
}
_DATA_URI = re.compile(r"^data:([\w/.+-]*)(;[\w=.+-]+)*;base64,", re.ASCII)

PrimId = tuple[int, int]


def _fail(path: Path, reason: str) -> MeshError:
    return MeshError(f"cannot read glTF {path}: {reason}")


@dataclass
class GltfPrimitive:
    """One mesh primitive: local-frame positions, triangles and where they are stored.

    id: (mesh index, primitive index) — the key of ``write_gltf_like``'s new_positions.
    V: (m, 3) float64 positions as stored (mesh local frame, file units — metres by the
    glTF convention). F: (t, 3) int64 triangles into V.
    position_accessor: index of the POSITION accessor (several primitives may share one).
    """

    id: PrimId
    mesh_name: str | None
    V: np.ndarray
    F: np.ndarray
    position_accessor: int
    material: int | None = None


@dataclass
class GltfScene:
    """A parsed glTF file: its primitives and everything needed to write it back.

    doc: the JSON document as parsed (plain dicts, every field kept).
    gltf: the pygltflib ``GLTF2`` model of the same document.
    instances: (node index, mesh index, world 4×4 float64) for every node of the default
    scene that carries a mesh (empty when the file has no scene: meshes are then taken
    once, at the identity).
    """

    path: Path
    kind: str                                   # "glb" or "gltf"
    doc: dict[str, Any]
    gltf: Any
    primitives: list[GltfPrimitive]
    instances: list[tuple[int, int, np.ndarray]]
    glb_bin: bytes | None = field(default=None, repr=False)
    glb_other_chunks: list[tuple[int, bytes]] = field(default_factory=list, repr=False)
    _buffers: dict[int, bytes] = field(default_factory=dict, repr=False)

    @property
    def folder(self) -> Path:
        return self.path.parent

    def primitive(self, pid: PrimId) -> GltfPrimitive:
        for p in self.primitives:
            if p.id == tuple(pid):
                return p
        raise MeshError(f"{self.path}: no mesh primitive {pid}")

    def mesh_count(self) -> int:
        return len(self.doc.get("meshes") or [])

    def mesh_name(self, mesh: int) -> str | None:
        name = (self.doc.get("meshes") or [])[mesh].get("name")
        return name if isinstance(name, str) and name else None

    def mesh_group(self, mesh: int) -> tuple[np.ndarray, np.ndarray, list[int], list[int]]:
        """All primitives of glTF mesh ``mesh`` as one mesh, in its local frame.

        Returns ``(V (m, 3), F (t, 3), accessors, offsets)``: each POSITION accessor used
        by the mesh's primitives appears once (primitives sharing one share its rows),
        ``offsets[j]`` is the first row of ``accessors[j]`` in V.
        """
        prims = [p for p in self.primitives if p.id[0] == mesh]
        accessors: list[int] = []
        offsets: list[int] = []
        Vs: list[np.ndarray] = []
        Fs: list[np.ndarray] = []
        row = 0
        for p in prims:
            if p.position_accessor not in accessors:
                accessors.append(p.position_accessor)
                offsets.append(row)
                Vs.append(p.V)
                row += len(p.V)
            Fs.append(p.F + offsets[accessors.index(p.position_accessor)])
        if not Vs:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), [], []
        return np.vstack(Vs), np.vstack(Fs), accessors, offsets

    # -- buffer access ---------------------------------------------------------------
    def buffer_bytes(self, index: int) -> bytes:
        """The bytes of buffer ``index`` (GLB chunk, data URI or side file), checked."""
        if index in self._buffers:
            return self._buffers[index]
        buffers = self.doc.get("buffers") or []
        if not (isinstance(index, int) and 0 <= index < len(buffers)):
            raise _fail(self.path, f"buffer {index} does not exist")
        buf = buffers[index]
        length = _nonneg_int(buf.get("byteLength"), self.path, f"buffer {index} byteLength")
        uri = buf.get("uri")
        if uri is None:
            if self.kind != "glb" or index != 0 or self.glb_bin is None:
                raise _fail(self.path, f"buffer {index} has no uri and no GLB binary chunk")
            data = self.glb_bin
        elif not isinstance(uri, str):
            raise _fail(self.path, f"buffer {index} uri is not a string")
        elif uri.startswith("data:"):
            data = _decode_data_uri(uri, self.path, f"buffer {index}")
        else:
            data = _read_side_file(self.folder, uri, self.path)
        if len(data) < length:
            raise _fail(self.path, f"buffer {index} holds {len(data)} bytes, its byteLength "
                                   f"says {length} (truncated file?)")
        self._buffers[index] = data
        return data

    def view_span(self, view_index: int) -> tuple[int, int, int, int | None]:
        """(buffer, byteOffset, byteLength, byteStride) of a bufferView, bounds-checked."""
        views = self.doc.get("bufferViews") or []
        if not (isinstance(view_index, int) and 0 <= view_index < len(views)):
            raise _fail(self.path, f"bufferView {view_index} does not exist")
        v = views[view_index]
        for ext in v.get("extensions") or {}:
            if ext in _UNSUPPORTED_EXTENSIONS:
                raise MeshError(f"{self.path}: {_UNSUPPORTED_EXTENSIONS[ext]} ({ext}) are not "
                                "supported; decompress the file first (e.g. gltf-transform)")
        buf = _nonneg_int(v.get("buffer"), self.path, f"bufferView {view_index} buffer")
        off = _nonneg_int(v.get("byteOffset", 0), self.path, f"bufferView {view_index} offset")
        length = _nonneg_int(v.get("byteLength"), self.path, f"bufferView {view_index} length")
        stride = v.get("byteStride")
        if stride is not None:
            stride = _nonneg_int(stride, self.path, f"bufferView {view_index} byteStride")
            if not 4 <= stride <= 252:
                raise _fail(self.path, f"bufferView {view_index} byteStride {stride} is "
                                       "outside [4, 252]")
        data = self.buffer_bytes(buf)
        if off + length > len(data):
            raise _fail(self.path, f"bufferView {view_index} ends at byte {off + length}, "
                                   f"past the end of buffer {buf} ({len(data)} bytes)")
        return buf, off, length, stride


# --------------------------------------------------------------------------- helpers


def _nonneg_int(value: Any, path: Path, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise _fail(path, f"{what} must be a non-negative integer, got {value!r}")
    return value


def _check_file(path: Path) -> int:
    """Size of a regular file that may be read; MeshError otherwise (FIFOs, devices...)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise _fail(path, "file does not exist") from None
    except OSError as exc:
        raise _fail(path, exc.strerror or str(exc)) from None
    if stat.S_ISDIR(st.st_mode):
        raise _fail(path, "it is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise _fail(path, "not a regular file (FIFO, device or socket)")
    if st.st_size > MAX_FILE_BYTES:
        raise _fail(path, f"the file has {st.st_size} bytes, more than the limit of "
                          f"{MAX_FILE_BYTES} (meshmark.formats_gltf.MAX_FILE_BYTES)")
    if st.st_size == 0:
        raise _fail(path, "file is empty")
    return st.st_size


def _side_path(folder: Path, uri: str, path: Path) -> Path:
    """The file a relative URI names, refusing anything that leaves ``folder``."""
    if "://" in uri or uri.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", uri) \
            or re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", uri):
        raise _fail(path, f"external URI {uri[:80]!r} is absolute or has a scheme; only "
                          "paths relative to the file's folder are read")
    rel = urllib.parse.unquote(uri)
    if "\x00" in rel or Path(rel).is_absolute():
        raise _fail(path, f"external URI {uri[:80]!r} is not a relative path")
    base = folder.resolve()
    target = (base / rel).resolve()
    if not target.is_relative_to(base):
        raise _fail(path, f"external URI {uri[:80]!r} leaves the file's folder")
    return target


def _read_side_file(folder: Path, uri: str, path: Path) -> bytes:
    target = _side_path(folder, uri, path)
    try:
        _check_file(target)
    except MeshError as exc:
        raise _fail(path, f"external buffer {uri[:80]!r}: {exc}") from None
    return target.read_bytes()


def _decode_data_uri(uri: str, path: Path, what: str) -> bytes:
    m = _DATA_URI.match(uri)
    if m is None:
        raise _fail(path, f"{what}: only base64 data URIs are supported")
    body = uri[m.end():]
    if len(body) * 3 // 4 > MAX_FILE_BYTES:
        raise _fail(path, f"{what}: data URI larger than the size limit")
    try:
        return base64.b64decode(body, validate=True)
    except (binascii.Error, ValueError):
        raise _fail(path, f"{what}: the data URI is not valid base64") from None


def _parse_glb(raw: bytes, path: Path) -> tuple[bytes, bytes | None, list[tuple[int, bytes]]]:
    """(JSON chunk, BIN chunk or None, other chunks) of a GLB, every length checked."""
    if len(raw) < 20:
        raise _fail(path, "too short for a GLB file")
    magic, version, length = raw[:4], *struct.unpack_from("<II", raw, 4)
    if magic != _GLB_MAGIC:
        raise _fail(path, "not a GLB file (bad magic; a .gltf text file named .glb?)")
    if version != 2:
        raise _fail(path, f"GLB version {version} is not supported (glTF 2.0 only)")
    if length != len(raw):
        raise _fail(path, f"the GLB header says {length} bytes, the file has {len(raw)} "
                          "(truncated or padded file)")
    pos = 12
    chunks: list[tuple[int, bytes]] = []
    while pos < length:
        if pos + 8 > length:
            raise _fail(path, "truncated GLB chunk header")
        clen, ctype = struct.unpack_from("<II", raw, pos)
        pos += 8
        if pos + clen > length:
            raise _fail(path, f"GLB chunk of {clen} bytes runs past the end of the file")
        chunks.append((ctype, raw[pos:pos + clen]))
        pos += clen
    if not chunks or chunks[0][0] != _CHUNK_JSON:
        raise _fail(path, "the first GLB chunk is not JSON")
    bin_chunk = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == _CHUNK_BIN else None
    others = [c for i, c in enumerate(chunks) if i > (1 if bin_chunk is not None else 0)]
    return chunks[0][1], bin_chunk, others


def _node_matrix(node: dict[str, Any], path: Path, index: int) -> np.ndarray:
    """Local 4×4 of a node: ``matrix`` (column-major) or T·R·S."""
    try:
        if "matrix" in node:
            M = np.asarray(node["matrix"], dtype=np.float64)
            if M.shape != (16,):
                raise ValueError
            M = M.reshape(4, 4).T
        else:
            t = np.asarray(node.get("translation", [0, 0, 0]), dtype=np.float64)
            q = np.asarray(node.get("rotation", [0, 0, 0, 1]), dtype=np.float64)
            s = np.asarray(node.get("scale", [1, 1, 1]), dtype=np.float64)
            if t.shape != (3,) or q.shape != (4,) or s.shape != (3,):
                raise ValueError
            x, y, z, w = q / (np.linalg.norm(q) or 1.0)
            R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                          [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                          [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            M = np.eye(4)
            M[:3, :3] = R * s[None, :]
            M[:3, 3] = t
    except (TypeError, ValueError):
        raise _fail(path, f"node {index} has a malformed transform") from None
    if not np.all(np.isfinite(M)):
        raise _fail(path, f"node {index} has a non-finite transform")
    return M


def _instances(doc: dict[str, Any], path: Path) -> list[tuple[int, int, np.ndarray]]:
    nodes = doc.get("nodes") or []
    scenes = doc.get("scenes") or []
    if not scenes:
        return []
    si = doc.get("scene", 0)
    if not (isinstance(si, int) and 0 <= si < len(scenes)):
        raise _fail(path, f"default scene {si!r} does not exist")
    out: list[tuple[int, int, np.ndarray]] = []
    stack = [(n, np.eye(4), 0) for n in reversed(scenes[si].get("nodes") or [])]
    seen: set[int] = set()
    while stack:
        n, parent, depth = stack.pop()
        if not (isinstance(n, int) and 0 <= n < len(nodes)):
            raise _fail(path, f"node {n!r} does not exist")
        if n in seen or depth > MAX_NODE_DEPTH:
            raise _fail(path, f"node {n} is reached twice (a cycle, or a node with two "
                              "parents), which glTF forbids")
        seen.add(n)
        M = parent @ _node_matrix(nodes[n], path, n)
        if "mesh" in nodes[n]:
            mi = nodes[n]["mesh"]
            if isinstance(mi, bool) or not isinstance(mi, int) or not 0 <= mi < len(
                    doc.get("meshes") or []):
                raise _fail(path, f"node {n} refers to mesh {mi!r}, which does not exist")
            out.append((n, mi, M))
        stack.extend((c, M, depth + 1) for c in reversed(nodes[n].get("children") or []))
    return out


def _read_accessor(scene: GltfScene, index: int) -> np.ndarray:
    """(count, n_components) float64 values of accessor ``index`` (normalised if asked)."""
    path = scene.path
    accessors = scene.doc.get("accessors") or []
    if not (isinstance(index, int) and 0 <= index < len(accessors)):
        raise _fail(path, f"accessor {index!r} does not exist")
    a = accessors[index]
    ctype = a.get("componentType")
    if ctype not in _COMPONENT:
        raise _fail(path, f"accessor {index} has unknown componentType {ctype!r}")
    kind = a.get("type")
    if kind not in _N_COMPONENTS:
        raise _fail(path, f"accessor {index} has unknown type {kind!r}")
    if kind.startswith("MAT"):
        raise _fail(path, f"accessor {index}: matrix accessors are not used by meshes")
    dt, nc = _COMPONENT[ctype], _N_COMPONENTS[kind]
    count = _nonneg_int(a.get("count"), path, f"accessor {index} count")
    elem = dt.itemsize * nc
    if a.get("bufferView") is None:
        if count * elem > MAX_FILE_BYTES:
            raise _fail(path, f"accessor {index} declares {count} elements, too many")
        raw = np.zeros((count, nc), dtype=dt)
    else:
        buf, off, length, stride = scene.view_span(a["bufferView"])
        aoff = _nonneg_int(a.get("byteOffset", 0), path, f"accessor {index} byteOffset")
        stride = stride or elem
        if stride < elem:
            raise _fail(path, f"accessor {index}: byteStride {stride} is smaller than an "
                              f"element ({elem} bytes)")
        need = aoff + (stride * (count - 1) + elem if count else 0)
        if need > length:
            raise _fail(path, f"accessor {index} needs {need} bytes of bufferView "
                              f"{a['bufferView']}, which has {length}")
        data = scene.buffer_bytes(buf)
        raw = np.ndarray((count, nc), dtype=dt, buffer=data, offset=off + aoff,
                         strides=(stride, dt.itemsize)).copy()
    sparse = a.get("sparse")
    if sparse:
        raw = _apply_sparse(scene, index, sparse, raw, dt, nc, count)
    with np.errstate(invalid="ignore"):  # signalling-NaN bytes; positions are checked later
        values = raw.astype(np.float64)
    if a.get("normalized") and ctype in _NORM_SCALE:
        values = np.maximum(values / _NORM_SCALE[ctype], -1.0)
    return values


def _apply_sparse(scene: GltfScene, index: int, sparse: dict[str, Any], raw: np.ndarray,
                  dt: np.dtype, nc: int, count: int) -> np.ndarray:
    path = scene.path
    n = _nonneg_int(sparse.get("count"), path, f"accessor {index} sparse count")
    if n > count:
        raise _fail(path, f"accessor {index}: {n} sparse values for {count} elements")
    ind, val = sparse.get("indices") or {}, sparse.get("values") or {}
    itype = ind.get("componentType")
    if itype not in (5121, 5123, 5125):
        raise _fail(path, f"accessor {index}: bad sparse index type {itype!r}")

    def block(spec: dict[str, Any], dtype: np.dtype, width: int, what: str) -> np.ndarray:
        _, off, length, _ = scene.view_span(spec.get("bufferView"))
        boff = _nonneg_int(spec.get("byteOffset", 0), path, f"accessor {index} sparse {what}")
        if boff + n * dtype.itemsize * width > length:
            raise _fail(path, f"accessor {index}: sparse {what} run past their bufferView")
        data = scene.buffer_bytes(scene.doc["bufferViews"][spec["bufferView"]]["buffer"])
        return np.frombuffer(data, dtype=dtype, count=n * width,
                             offset=off + boff).reshape(n, width)

    idx = block(ind, _COMPONENT[itype], 1, "indices").ravel().astype(np.int64)
    vals = block(val, dt, nc, "values")
    if n and idx.max() >= count:
        raise _fail(path, f"accessor {index}: sparse index {int(idx.max())} >= count {count}")
    raw = raw.copy()
    raw[idx] = vals
    return raw


def _triangles(mode: int, idx: np.ndarray, path: Path, pid: PrimId) -> np.ndarray:
    if mode == 4:
        if len(idx) % 3:
            raise _fail(path, f"primitive {pid}: {len(idx)} indices, not a multiple of 3")
        return idx.reshape(-1, 3)
    if len(idx) < 3:
        return np.zeros((0, 3), dtype=np.int64)
    i = np.arange(len(idx) - 2)
    if mode == 5:  # strip: every other triangle flips its winding
        a, b, c = idx[i], idx[i + 1], idx[i + 2]
        odd = (i % 2) == 1
        return np.stack([a, np.where(odd, c, b), np.where(odd, b, c)], axis=1)
    return np.stack([np.full(len(i), idx[0]), idx[i + 1], idx[i + 2]], axis=1)  # fan


# --------------------------------------------------------------------------- reading


def read_gltf(path: str | os.PathLike) -> GltfScene:
    """Read a .gltf or .glb file; list every triangle mesh primitive.

    Returns a ``GltfScene`` whose ``primitives`` hold V (m, 3) float64 in the mesh's
    local frame and F (t, 3) int64, one per (mesh, primitive) with a triangle mode.
    Raises ``MeshError`` (one line) for anything malformed, hostile or unsupported.
    """
    p = Path(path)
    try:
        return _read_gltf(p)
    except MeshError:
        raise
    except (KeyError, TypeError, AttributeError, IndexError, ValueError, OverflowError,
            RecursionError) as exc:
        # a field of the wrong type or shape somewhere in a hostile document: one line,
        # never a traceback (the checks above name the common cases precisely)
        raise _fail(p, f"malformed glTF document ({type(exc).__name__}: "
                       f"{str(exc)[:80]})") from None


def _read_gltf(p: Path) -> GltfScene:
    import pygltflib

    _check_file(p)
    ext = p.suffix.lower()
    if ext not in (".gltf", ".glb"):
        raise _fail(p, f"unknown extension {p.suffix!r} (expected .gltf or .glb)")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise _fail(p, exc.strerror or str(exc)) from None
    glb_bin, others = None, []
    if raw[:4] == _GLB_MAGIC:
        json_bytes, glb_bin, others = _parse_glb(raw, p)
        kind = "glb"
    elif ext == ".glb":
        raise _fail(p, "not a GLB file (bad magic)")
    else:
        json_bytes, kind = raw, "gltf"
    try:
        text = json_bytes.decode("utf-8-sig")
        doc = json.loads(text)
    except (UnicodeDecodeError, ValueError) as exc:
        raise _fail(p, f"the JSON is invalid ({str(exc)[:80]})") from None
    if not isinstance(doc, dict):
        raise _fail(p, "the JSON document is not an object")
    version = str((doc.get("asset") or {}).get("version", ""))
    if not version.startswith("2."):
        raise _fail(p, f"asset version {version!r} is not glTF 2.x")
    for ext_name in doc.get("extensionsRequired") or []:
        if ext_name in _UNSUPPORTED_EXTENSIONS:
            raise MeshError(f"{p}: {_UNSUPPORTED_EXTENSIONS[ext_name]} ({ext_name}) are not "
                            "supported; decompress the file first (e.g. gltf-transform)")
    for key in ("meshes", "accessors", "bufferViews", "buffers", "nodes"):
        if not isinstance(doc.get(key, []), list):
            raise _fail(p, f"field {key!r} is not a list")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = pygltflib.GLTF2.from_json(text, infer_missing=True)
    except Exception as exc:  # noqa: BLE001 - pygltflib raises anything on bad JSON
        raise _fail(p, f"pygltflib cannot parse the document ({type(exc).__name__})") from None
    scene = GltfScene(p, kind, doc, model, [], [], glb_bin, others)
    scene.instances = _instances(doc, p)
    for mi, mesh in enumerate(doc.get("meshes") or []):
        prims = mesh.get("primitives") if isinstance(mesh, dict) else None
        if not isinstance(prims, list):
            raise _fail(p, f"mesh {mi} has no primitives list")
        for pi, prim in enumerate(prims):
            pid = (mi, pi)
            for ext_name in prim.get("extensions") or {}:
                if ext_name in _UNSUPPORTED_EXTENSIONS:
                    raise MeshError(f"{p}: {_UNSUPPORTED_EXTENSIONS[ext_name]} ({ext_name}) "
                                    "are not supported; decompress the file first")
            mode = prim.get("mode", 4)
            if mode not in (4, 5, 6):
                continue  # points and lines carry no surface; they are kept, not marked
            pos = (prim.get("attributes") or {}).get("POSITION")
            if pos is None:
                continue
            acc = doc["accessors"][pos] if isinstance(pos, int) and 0 <= pos < len(
                doc.get("accessors") or []) else None
            if acc is None or acc.get("type") != "VEC3":
                raise _fail(p, f"primitive {pid}: POSITION must be a VEC3 accessor")
            V = _read_accessor(scene, pos)
            if not np.all(np.isfinite(V)):
                raise _fail(p, f"primitive {pid}: NaN or infinite positions")
            if prim.get("indices") is None:
                idx = np.arange(len(V), dtype=np.int64)
            else:
                ia = doc["accessors"][prim["indices"]] if isinstance(prim["indices"], int) \
                    and 0 <= prim["indices"] < len(doc["accessors"]) else None
                if ia is None or ia.get("type") != "SCALAR" or ia.get("componentType") not in (
                        5121, 5123, 5125):
                    raise _fail(p, f"primitive {pid}: indices must be an unsigned SCALAR "
                                   "accessor")
                idx = _read_accessor(scene, prim["indices"]).ravel().astype(np.int64)
                if len(idx) and idx.max() >= len(V):
                    raise _fail(p, f"primitive {pid}: index {int(idx.max())} >= vertex count "
                                   f"{len(V)}")
            F = _triangles(mode, idx, p, pid)
            scene.primitives.append(GltfPrimitive(pid, mesh.get("name"), V, F, pos,
                                                  prim.get("material")))
    return scene


def load_gltf_mesh(path: str | os.PathLike, *, weld: bool = False
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle of the default scene as one mesh, node transforms applied.

    For verifying a suspect (which is registered onto the original anyway). Each mesh is
    taken once per node instancing it; a file without scenes takes every mesh once, at
    the identity. A mirroring transform (negative determinant) flips the triangles'
    winding back. weld: merge coincident vertices (``meshmark.welding.weld``, exact) —
    the seam copies glTF makes.

    Returns ``(V (m, 3) float64 world frame, F (t, 3) int64)``.
    """
    scene = read_gltf(path)
    places = scene.instances or [(-1, mi, np.eye(4)) for mi in range(scene.mesh_count())]
    Vs: list[np.ndarray] = []
    Fs: list[np.ndarray] = []
    row = 0
    for _, mi, M in places:
        V, F, _, _ = scene.mesh_group(mi)
        if not len(F):
            continue
        W = V @ M[:3, :3].T + M[:3, 3]
        if np.linalg.det(M[:3, :3]) < 0:
            F = F[:, [0, 2, 1]]
        Vs.append(W)
        Fs.append(F + row)
        row += len(W)
    if not Vs:
        raise _fail(scene.path, "the scene has no triangle mesh")
    V, F = np.vstack(Vs), np.vstack(Fs)
    if weld:
        from .welding import weld as _weld

        V, F, _ = _weld(V, F)
    return V, F


# --------------------------------------------------------------------------- writing


def _encode(values: np.ndarray, acc: dict[str, Any], where: str) -> np.ndarray:
    """Positions (n, 3) float64 → the accessor's stored component type."""
    ctype = acc["componentType"]
    dt = _COMPONENT[ctype]
    if ctype == 5126:
        out = values.astype(dt)
        if not np.all(np.isfinite(out)):
            raise MeshError(f"{where}: positions overflow float32")
        return out
    # KHR_mesh_quantization: round to the integer grid the file uses
    scaled = values * _NORM_SCALE[ctype] if acc.get("normalized") else values
    q = np.rint(scaled)
    info = np.iinfo(dt)
    if q.min() < info.min or q.max() > info.max:
        raise MeshError(f"{where}: new positions leave the range of the file's quantised "
                        f"{dt.name} positions")
    return q.astype(dt)


def _decoded(stored: np.ndarray, acc: dict[str, Any]) -> np.ndarray:
    vals = stored.astype(np.float64)
    if acc.get("normalized") and acc["componentType"] in _NORM_SCALE:
        vals = np.maximum(vals / _NORM_SCALE[acc["componentType"]], -1.0)
    return vals


def _json_number(x: float) -> int | float:
    return int(x) if float(x).is_integer() and abs(x) < 2 ** 53 else float(x)


def write_gltf_like(scene: GltfScene, new_positions: dict[PrimId, np.ndarray],
                    out_path: str | os.PathLike, *, force: bool = False) -> Path:
    """Write ``scene`` to ``out_path`` with new positions for some primitives.

    Args:
        scene: from ``read_gltf``.
        new_positions: {(mesh, primitive): (m, 3) float64 local-frame positions}; m must
            be the primitive's vertex count. Primitives sharing a POSITION accessor must
            get equal positions (give one of them).
        out_path: .glb for a GLB input, .gltf for a .gltf input. Rewritten external
            buffers of a .gltf go to ``<out stem>.bin`` (``<out stem>.<buffer>.bin`` when
            several are rewritten); other side files are referenced as they are, and
            copied next to the output when it is in another folder.
        force: overwrite existing files.

    Only the POSITION bytes of the given primitives and those accessors' min/max change.
    Every file is written to a temporary name in the target folder first and renamed at
    the end (the main file last), so a failure leaves no partial output.
    """
    out = Path(out_path)
    want = ".glb" if scene.kind == "glb" else ".gltf"
    if out.suffix.lower() != want:
        raise MeshError(f"cannot write {out}: a {scene.kind.upper()} input is written as "
                        f"{want} (converting between .gltf and .glb is not supported)")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise MeshError(f"cannot write {out}: folder {folder} does not exist")
    if out.is_dir():
        raise MeshError(f"cannot write {out}: it is a directory")
    if out.exists() and not force:
        raise MeshError(f"{out} exists; use --force to overwrite it")
    doc = json.loads(json.dumps(scene.doc))  # deep copy, plain JSON values
    # -- group by accessor and check -------------------------------------------------
    per_accessor: dict[int, np.ndarray] = {}
    for pid, V_new in new_positions.items():
        prim = scene.primitive(pid)
        V_new = np.asarray(V_new, dtype=np.float64)
        if V_new.shape != prim.V.shape:
            raise MeshError(f"new positions of primitive {tuple(pid)} have shape "
                            f"{V_new.shape}, the file's have {prim.V.shape}")
        if not np.all(np.isfinite(V_new)):
            raise MeshError(f"new positions of primitive {tuple(pid)} are not finite")
        a = prim.position_accessor
        if a in per_accessor and not np.array_equal(per_accessor[a], V_new):
            raise MeshError(f"primitives sharing POSITION accessor {a} were given different "
                            "positions")
        per_accessor[a] = V_new
    # -- patch buffers ---------------------------------------------------------------
    patched: dict[int, bytearray] = {}
    for a, V_new in per_accessor.items():
        acc = doc["accessors"][a]
        where = f"{out}: POSITION accessor {a}"
        if acc.get("sparse"):
            raise MeshError(f"{where} is sparse; writing sparse positions is not supported")
        if acc.get("bufferView") is None:
            raise MeshError(f"{where} has no bufferView to write into")
        buf, off, _, stride = scene.view_span(acc["bufferView"])
        dt = _COMPONENT[acc["componentType"]]
        stride = stride or dt.itemsize * 3
        if buf not in patched:
            patched[buf] = bytearray(scene.buffer_bytes(buf))
        stored = _encode(V_new, acc, where)
        view = np.ndarray((len(V_new), 3), dtype=dt, buffer=patched[buf],
                          offset=off + int(acc.get("byteOffset", 0)),
                          strides=(stride, dt.itemsize))
        view[...] = stored
        vals = _decoded(stored, acc)
        acc["min"] = [_json_number(x) for x in vals.min(axis=0)]
        acc["max"] = [_json_number(x) for x in vals.max(axis=0)]
    # -- stage files -----------------------------------------------------------------
    staged: list[tuple[Path, bytes]] = []
    if scene.kind == "glb":
        bin_chunk = scene.glb_bin
        for buf, data in patched.items():
            uri = doc["buffers"][buf].get("uri")
            if uri is None:
                bin_chunk = bytes(data)
            else:
                staged.extend(_restage_uri_buffer(scene, doc, buf, data, out, len(patched)))
        staged.append((out, _glb_bytes(doc, bin_chunk, scene.glb_other_chunks)))
    else:
        for buf, data in patched.items():
            staged.extend(_restage_uri_buffer(scene, doc, buf, data, out, len(patched)))
        staged.extend(_copied_side_files(scene, doc, out, force, set(patched)))
        staged.append((out, (json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
                       .encode("utf-8")))
    _commit(staged, force, scene)
    return out


def _restage_uri_buffer(scene: GltfScene, doc: dict[str, Any], buf: int, data: bytearray,
                        out: Path, n_patched: int) -> list[tuple[Path, bytes]]:
    """A rewritten buffer stored in a data URI (re-encoded) or a side file (renamed)."""
    uri = doc["buffers"][buf]["uri"]
    if uri.startswith("data:"):
        prefix = uri[:_DATA_URI.match(uri).end()]
        doc["buffers"][buf]["uri"] = prefix + base64.b64encode(bytes(data)).decode("ascii")
        return []
    name = f"{out.stem}.bin" if n_patched == 1 else f"{out.stem}.{buf}.bin"
    doc["buffers"][buf]["uri"] = urllib.parse.quote(name)
    return [(out.parent / name, bytes(data))]


def _copied_side_files(scene: GltfScene, doc: dict[str, Any], out: Path, force: bool,
                       rewritten: set[int]) -> list[tuple[Path, bytes]]:
    """Untouched side files (buffers, images) the output still references.

    Same folder: nothing to do. Another folder: copied with their relative path (an
    existing identical file is left alone; a different one needs ``force``).
    """
    src, dst = scene.folder.resolve(), out.parent.resolve()
    if src == dst:
        return []
    staged: list[tuple[Path, bytes]] = []
    for kind in ("buffers", "images"):
        for i, item in enumerate(doc.get(kind) or []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if not isinstance(uri, str) or uri.startswith("data:") or (
                    kind == "buffers" and i in rewritten):
                continue
            source = _side_path(scene.folder, uri, scene.path)
            target = _side_path(out.parent, uri, out)
            if not source.is_file():
                raise MeshError(f"cannot write {out}: side file {uri!r} of the input is "
                                "missing, so it cannot be copied")
            _check_file(source)
            data = source.read_bytes()
            if target.exists():
                if target.read_bytes() == data:
                    continue
                if not force:
                    raise MeshError(f"{target} exists with other content; use --force")
            staged.append((target, data))
    return staged


def _glb_bytes(doc: dict[str, Any], bin_chunk: bytes | None,
               others: list[tuple[int, bytes]]) -> bytes:
    js = json.dumps(doc, separators=(",", ":"), ensure_ascii=False).encode("utf-8")
    js += b" " * (-len(js) % 4)  # the JSON chunk is padded with spaces (glTF §4.4.3.1)
    parts = [struct.pack("<II", len(js), _CHUNK_JSON), js]
    if bin_chunk is not None:
        b = bytes(bin_chunk) + b"\0" * (-len(bin_chunk) % 4)
        parts += [struct.pack("<II", len(b), _CHUNK_BIN), b]
    for ctype, data in others:
        parts += [struct.pack("<II", len(data), ctype), data]
    body = b"".join(parts)
    return _GLB_MAGIC + struct.pack("<II", 2, 12 + len(body)) + body


def _commit(staged: list[tuple[Path, bytes]], force: bool, scene: GltfScene) -> None:
    """Write every staged file to a temp name, then rename them all (main file last)."""
    inputs = {scene.path.resolve()}
    for item in scene.doc.get("buffers") or []:
        uri = item.get("uri") if isinstance(item, dict) else None
        if isinstance(uri, str) and not uri.startswith("data:"):
            inputs.add(_side_path(scene.folder, uri, scene.path))
    for target, _ in staged[:-1]:
        if target.resolve() in inputs:
            raise MeshError(f"cannot write {target}: it is one of the input's files; choose "
                            "another output name")
        if target.exists() and not force:
            raise MeshError(f"{target} exists; use --force to overwrite it")
    temps: list[tuple[str, Path]] = []
    mask = os.umask(0o022)
    os.umask(mask)
    try:
        for target, data in staged:
            # copied side files keep their sub-folder (e.g. textures/)
            target.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp",
                                       dir=target.parent)
            temps.append((tmp, target))
            os.fchmod(fd, 0o666 & ~mask)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        for tmp, target in temps:
            os.replace(tmp, target)
    except BaseException:
        for tmp, _ in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


# --------------------------------------------------------------------------- embed/verify


def _label(name: str | None, index: int, used: set[str]) -> str:
    base = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:48] if name else ""
    label = base or f"mesh{index}"
    if label in used:
        label = f"{label}-{index}"
    used.add(label)
    return label


def mesh_labels(scene: GltfScene) -> dict[int, str]:
    """{mesh index: label}: the mesh's name reduced to [A-Za-z0-9_-] (at most 48
    characters), ``mesh<i>`` when unnamed, ``-<i>`` appended when two labels collide."""
    used: set[str] = set()
    return {mi: _label(scene.mesh_name(mi), mi, used) for mi in range(scene.mesh_count())}


def gltf_key_paths(scene: GltfScene, key_path: str | os.PathLike) -> dict[int, Path]:
    """{mesh index: key file} under the multi-mesh key policy (docs/FORMATS.md).

    A file with one glTF mesh uses ``key_path`` itself; a file with several uses one key
    per mesh, ``<key stem>.<mesh label><key suffix>`` beside it (``mesh_labels``).
    """
    kp = Path(key_path)
    if scene.mesh_count() == 1:
        return {0: kp}
    return {mi: kp.with_name(f"{kp.stem}.{label}{kp.suffix or '.json'}")
            for mi, label in mesh_labels(scene).items()}


def embed_gltf(path_in: str | os.PathLike, path_out: str | os.PathLike,
               key_path: str | os.PathLike, *, force: bool = False, weld_tol: float = 0.0,
               **embed_kwargs: Any) -> dict[str, Any]:
    """Mark a glTF file mesh by mesh; write the marked file and one key per mesh.

    Each glTF mesh (all its primitives together, seam copies welded with
    ``meshmark.welding``) is marked with ``meshmark.embed`` in its local frame, so every
    node instancing it carries the mark. Keys follow ``gltf_key_paths``; each records
    ``extra['gltf'] = {mesh, name, vertices}`` and ``extra['welded']``. Meshes too small
    for the payload are left unmarked and listed under ``skipped``; if no mesh can be
    marked, nothing is written and ``PayloadError`` is raised.
    seed: one seed for every mesh if given; else a fresh random one per mesh.

    Returns {"output": path, "meshes": [{mesh, name, key, vertices, welded_vertices}],
    "skipped": [{mesh, name, reason}]}.
    """
    from .welding import embed_welded

    scene = read_gltf(path_in)
    keys = gltf_key_paths(scene, key_path)
    out = Path(path_out)
    for target in [out, *keys.values()]:
        if target.exists() and not force:
            raise MeshmarkError(f"{target} exists; use --force to overwrite it")
    owner: dict[int, int] = {}
    for p in scene.primitives:
        if owner.setdefault(p.position_accessor, p.id[0]) != p.id[0]:
            raise MeshError(f"{scene.path}: POSITION accessor {p.position_accessor} is shared "
                            "by two meshes; marking them separately is not supported")
    new_positions: dict[PrimId, np.ndarray] = {}
    marked: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []
    staged_keys = []
    for mi in range(scene.mesh_count()):
        V, F, accessors, offsets = scene.mesh_group(mi)
        name = scene.mesh_name(mi)
        if not len(F):
            skipped.append({"mesh": mi, "name": name, "reason": "no triangles"})
            continue
        kw = dict(embed_kwargs)
        if kw.get("seed") is None:
            kw["seed"] = secrets.randbelow(2 ** 31)
        try:
            V_w, key = embed_welded(V, F, tol=weld_tol, **kw)
        except (PayloadError, MeshError) as exc:
            skipped.append({"mesh": mi, "name": name, "reason": str(exc)})
            continue
        key.extra = {**key.extra, "gltf": {"mesh": mi, "name": name, "vertices": int(len(V))}}
        for p in scene.primitives:
            if p.id[0] == mi:
                j = accessors.index(p.position_accessor)
                new_positions[p.id] = V_w[offsets[j]:offsets[j] + len(p.V)]
        staged_keys.append((keys[mi], key))
        marked.append({"mesh": mi, "name": name, "key": str(keys[mi]), "vertices": len(V),
                       "welded_vertices": key.extra["welded"]["welded_vertices"]})
    if not marked:
        raise PayloadError(f"{scene.path}: no mesh could be marked ("
                           + "; ".join(f"mesh {s['mesh']}: {s['reason']}" for s in skipped)
                           + ")")
    # all or nothing: a failure after the first file removes what this call created
    created: list[Path] = []
    try:
        for target in [out, *(p for p, _ in staged_keys)]:
            if not target.exists():
                created.append(target)
        write_gltf_like(scene, new_positions, out, force=force)
        for path, key in staged_keys:
            key.save(path, force=force)
    except BaseException:
        for target in created:
            target.unlink(missing_ok=True)
        raise
    return {"output": str(out), "meshes": marked, "skipped": skipped}


def verify_gltf(original: str | os.PathLike, suspect: str | os.PathLike | tuple,
                key_path: str | os.PathLike, **verify_kwargs: Any) -> dict[str, Any]:
    """Verify every marked mesh of a glTF original in a suspect.

    original: the unmarked .gltf/.glb. key_path: as given to ``embed_gltf`` (the per-mesh
    keys are found with ``gltf_key_paths``; meshes without a key file are not checked).
    suspect: a .gltf/.glb path or a ``(V, F)`` pair (any other format, loaded by the
    caller). For a glTF suspect whose mesh of the same index has the original's vertex
    count and triangles (a marked or attacked copy of the same file), that mesh is
    compared in its local frame; otherwise the whole suspect scene (world frame, welded)
    is registered onto each original mesh.

    Returns {mesh label (``mesh_labels``): VerifyResult}.
    """
    from .key import Key
    from .welding import verify_welded, weld

    scene = read_gltf(original)
    labels = mesh_labels(scene)
    keys = {mi: p for mi, p in gltf_key_paths(scene, key_path).items() if p.exists()}
    if not keys:
        raise KeyFormatError(f"no key file found for {scene.path} (looked for "
                             + ", ".join(str(p) for p in gltf_key_paths(scene, key_path)
                                         .values())[:300] + ")")
    sus_scene: GltfScene | None = None
    whole: tuple[np.ndarray, np.ndarray] | None = None
    if isinstance(suspect, tuple):
        whole = (np.asarray(suspect[0], dtype=np.float64), np.asarray(suspect[1]))
    else:
        sus_scene = read_gltf(suspect)
    results: dict[str, Any] = {}
    for mi, kp in keys.items():
        key = Key.load(kp)
        V0, F0, _, _ = scene.mesh_group(mi)
        Vs = Fs = None
        if sus_scene is not None and mi < sus_scene.mesh_count():
            Vm, Fm, _, _ = sus_scene.mesh_group(mi)
            if Vm.shape == V0.shape and np.array_equal(Fm, F0):
                Vs, Fs = Vm, Fm
        if Vs is None:
            if whole is None:
                Vw, Fw = load_gltf_mesh(sus_scene.path)
                whole = weld(Vw, Fw)[:2]
            Vs, Fs = whole
        results[labels[mi]] = verify_welded(V0, F0, Vs, Fs, key, **verify_kwargs)
    return results

