"""glTF 2.0 (``.gltf``, ``.glb``) read, for marking and verifying real assets.

``read_gltf`` lists every mesh primitive of the file with its vertex positions ``V``
(m, 3) float64 **in the mesh's local frame** (node transforms are *not* applied: that is
the frame the POSITION accessor stores, so marked positions can be written back where
they came from — ``meshmark.formats.gltf_write`` — and a mesh instanced by several nodes
is one mesh) and its triangles ``F`` (t, 3) int64. ``load_gltf_mesh`` is the other view,
for verifying a suspect: all primitives of the default scene concatenated with their node
transforms applied (world frame); the suspect is registered onto the original anyway.
That view, welded, is what the loader table (``meshmark.formats.load_mesh``) returns for
a ``.gltf``/``.glb``.

Supported: primitives of mode TRIANGLES (4), TRIANGLE_STRIP (5) and TRIANGLE_FAN (6),
indexed or not; accessors of every component type (float, and the integer types of
KHR_mesh_quantization, normalised or not), any byteStride, sparse accessors (read; a
sparse POSITION accessor is not written back); buffers in the GLB binary chunk, in data
URIs, or in files beside the .gltf. Refused with a one-line ``MeshError``: Draco or
meshopt compression, points/lines, URIs that are absolute, have a scheme or leave the
file's folder, files larger than ``MAX_FILE_BYTES``, and any accessor, view or buffer
whose declared sizes do not fit (checked before anything is allocated;
``meshmark.formats.gltf_container``).

pygltflib provides the document model (``GLTF2``), imported on first use so that
``import meshmark`` does not need it.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MeshError
from .common import LoadedMesh
from .gltf_container import (
    COMPONENT,
    GLB_MAGIC,
    MAX_FILE_BYTES,
    MAX_NODE_DEPTH,
    N_COMPONENTS,
    NORM_SCALE,
    UNSUPPORTED_EXTENSIONS,
    PrimId,
    check_file,
    decode_data_uri,
    fail,
    nonneg_int,
    parse_glb,
    read_side_file,
)

__all__ = ["MAX_FILE_BYTES", "GltfPrimitive", "GltfScene", "PrimId", "load_gltf_mesh",
           "read_gltf", "read_for_table"]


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
            raise fail(self.path, f"buffer {index} does not exist")
        buf = buffers[index]
        length = nonneg_int(buf.get("byteLength"), self.path, f"buffer {index} byteLength")
        uri = buf.get("uri")
        if uri is None:
            if self.kind != "glb" or index != 0 or self.glb_bin is None:
                raise fail(self.path, f"buffer {index} has no uri and no GLB binary chunk")
            data = self.glb_bin
        elif not isinstance(uri, str):
            raise fail(self.path, f"buffer {index} uri is not a string")
        elif uri.startswith("data:"):
            data = decode_data_uri(uri, self.path, f"buffer {index}")
        else:
            data = read_side_file(self.folder, uri, self.path)
        if len(data) < length:
            raise fail(self.path, f"buffer {index} holds {len(data)} bytes, its byteLength "
                                   f"says {length} (truncated file?)")
        self._buffers[index] = data
        return data

    def view_span(self, view_index: int) -> tuple[int, int, int, int | None]:
        """(buffer, byteOffset, byteLength, byteStride) of a bufferView, bounds-checked."""
        views = self.doc.get("bufferViews") or []
        if not (isinstance(view_index, int) and 0 <= view_index < len(views)):
            raise fail(self.path, f"bufferView {view_index} does not exist")
        v = views[view_index]
        for ext in v.get("extensions") or {}:
            if ext in UNSUPPORTED_EXTENSIONS:
                raise MeshError(f"{self.path}: {UNSUPPORTED_EXTENSIONS[ext]} ({ext}) are not "
                                "supported; decompress the file first (e.g. gltf-transform)")
        buf = nonneg_int(v.get("buffer"), self.path, f"bufferView {view_index} buffer")
        off = nonneg_int(v.get("byteOffset", 0), self.path, f"bufferView {view_index} offset")
        length = nonneg_int(v.get("byteLength"), self.path, f"bufferView {view_index} length")
        stride = v.get("byteStride")
        if stride is not None:
            stride = nonneg_int(stride, self.path, f"bufferView {view_index} byteStride")
            if not 4 <= stride <= 252:
                raise fail(self.path, f"bufferView {view_index} byteStride {stride} is "
                                       "outside [4, 252]")
        data = self.buffer_bytes(buf)
        if off + length > len(data):
            raise fail(self.path, f"bufferView {view_index} ends at byte {off + length}, "
                                   f"past the end of buffer {buf} ({len(data)} bytes)")
        return buf, off, length, stride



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
        raise fail(path, f"node {index} has a malformed transform") from None
    if not np.all(np.isfinite(M)):
        raise fail(path, f"node {index} has a non-finite transform")
    return M


def _instances(doc: dict[str, Any], path: Path) -> list[tuple[int, int, np.ndarray]]:
    nodes = doc.get("nodes") or []
    scenes = doc.get("scenes") or []
    if not scenes:
        return []
    si = doc.get("scene", 0)
    if not (isinstance(si, int) and 0 <= si < len(scenes)):
        raise fail(path, f"default scene {si!r} does not exist")
    out: list[tuple[int, int, np.ndarray]] = []
    stack = [(n, np.eye(4), 0) for n in reversed(scenes[si].get("nodes") or [])]
    seen: set[int] = set()
    while stack:
        n, parent, depth = stack.pop()
        if not (isinstance(n, int) and 0 <= n < len(nodes)):
            raise fail(path, f"node {n!r} does not exist")
        if n in seen or depth > MAX_NODE_DEPTH:
            raise fail(path, f"node {n} is reached twice (a cycle, or a node with two "
                              "parents), which glTF forbids")
        seen.add(n)
        M = parent @ _node_matrix(nodes[n], path, n)
        if "mesh" in nodes[n]:
            mi = nodes[n]["mesh"]
            if isinstance(mi, bool) or not isinstance(mi, int) or not 0 <= mi < len(
                    doc.get("meshes") or []):
                raise fail(path, f"node {n} refers to mesh {mi!r}, which does not exist")
            out.append((n, mi, M))
        stack.extend((c, M, depth + 1) for c in reversed(nodes[n].get("children") or []))
    return out


def _read_accessor(scene: GltfScene, index: int) -> np.ndarray:
    """(count, n_components) float64 values of accessor ``index`` (normalised if asked)."""
    path = scene.path
    accessors = scene.doc.get("accessors") or []
    if not (isinstance(index, int) and 0 <= index < len(accessors)):
        raise fail(path, f"accessor {index!r} does not exist")
    a = accessors[index]
    ctype = a.get("componentType")
    if ctype not in COMPONENT:
        raise fail(path, f"accessor {index} has unknown componentType {ctype!r}")
    kind = a.get("type")
    if kind not in N_COMPONENTS:
        raise fail(path, f"accessor {index} has unknown type {kind!r}")
    if kind.startswith("MAT"):
        raise fail(path, f"accessor {index}: matrix accessors are not used by meshes")
    dt, nc = COMPONENT[ctype], N_COMPONENTS[kind]
    count = nonneg_int(a.get("count"), path, f"accessor {index} count")
    elem = dt.itemsize * nc
    if a.get("bufferView") is None:
        if count * elem > MAX_FILE_BYTES:
            raise fail(path, f"accessor {index} declares {count} elements, too many")
        raw = np.zeros((count, nc), dtype=dt)
    else:
        buf, off, length, stride = scene.view_span(a["bufferView"])
        aoff = nonneg_int(a.get("byteOffset", 0), path, f"accessor {index} byteOffset")
        stride = stride or elem
        if stride < elem:
            raise fail(path, f"accessor {index}: byteStride {stride} is smaller than an "
                              f"element ({elem} bytes)")
        need = aoff + (stride * (count - 1) + elem if count else 0)
        if need > length:
            raise fail(path, f"accessor {index} needs {need} bytes of bufferView "
                              f"{a['bufferView']}, which has {length}")
        data = scene.buffer_bytes(buf)
        raw = np.ndarray((count, nc), dtype=dt, buffer=data, offset=off + aoff,
                         strides=(stride, dt.itemsize)).copy()
    sparse = a.get("sparse")
    if sparse:
        raw = _apply_sparse(scene, index, sparse, raw, dt, nc, count)
    with np.errstate(invalid="ignore"):  # signalling-NaN bytes; positions are checked later
        values = raw.astype(np.float64)
    if a.get("normalized") and ctype in NORM_SCALE:
        values = np.maximum(values / NORM_SCALE[ctype], -1.0)
    return values


def _apply_sparse(scene: GltfScene, index: int, sparse: dict[str, Any], raw: np.ndarray,
                  dt: np.dtype, nc: int, count: int) -> np.ndarray:
    path = scene.path
    n = nonneg_int(sparse.get("count"), path, f"accessor {index} sparse count")
    if n > count:
        raise fail(path, f"accessor {index}: {n} sparse values for {count} elements")
    ind, val = sparse.get("indices") or {}, sparse.get("values") or {}
    itype = ind.get("componentType")
    if itype not in (5121, 5123, 5125):
        raise fail(path, f"accessor {index}: bad sparse index type {itype!r}")

    def block(spec: dict[str, Any], dtype: np.dtype, width: int, what: str) -> np.ndarray:
        _, off, length, _ = scene.view_span(spec.get("bufferView"))
        boff = nonneg_int(spec.get("byteOffset", 0), path, f"accessor {index} sparse {what}")
        if boff + n * dtype.itemsize * width > length:
            raise fail(path, f"accessor {index}: sparse {what} run past their bufferView")
        data = scene.buffer_bytes(scene.doc["bufferViews"][spec["bufferView"]]["buffer"])
        return np.frombuffer(data, dtype=dtype, count=n * width,
                             offset=off + boff).reshape(n, width)

    idx = block(ind, COMPONENT[itype], 1, "indices").ravel().astype(np.int64)
    vals = block(val, dt, nc, "values")
    if n and idx.max() >= count:
        raise fail(path, f"accessor {index}: sparse index {int(idx.max())} >= count {count}")
    raw = raw.copy()
    raw[idx] = vals
    return raw


def _triangles(mode: int, idx: np.ndarray, path: Path, pid: PrimId) -> np.ndarray:
    if mode == 4:
        if len(idx) % 3:
            raise fail(path, f"primitive {pid}: {len(idx)} indices, not a multiple of 3")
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


def read_gltf(path: str | os.PathLike, *, raw: bytes | None = None) -> GltfScene:
    """Read a .gltf or .glb file; list every triangle mesh primitive.

    Returns a ``GltfScene`` whose ``primitives`` hold V (m, 3) float64 in the mesh's
    local frame and F (t, 3) int64, one per (mesh, primitive) with a triangle mode.
    Raises ``MeshError`` (one line) for anything malformed, hostile or unsupported.
    """
    p = Path(path)
    try:
        return _read_gltf(p, raw)
    except MeshError:
        raise
    except (KeyError, TypeError, AttributeError, IndexError, ValueError, OverflowError,
            RecursionError) as exc:
        # a field of the wrong type or shape somewhere in a hostile document: one line,
        # never a traceback (the checks above name the common cases precisely)
        raise fail(p, f"malformed glTF document ({type(exc).__name__}: "
                       f"{str(exc)[:80]})") from None


def _read_gltf(p: Path, raw: bytes | None) -> GltfScene:
    import pygltflib

    check_file(p)
    ext = p.suffix.lower()
    if ext not in (".gltf", ".glb"):
        raise fail(p, f"unknown extension {p.suffix!r} (expected .gltf or .glb)")
    try:
        if raw is None:  # the loader table has read the bytes already
            raw = p.read_bytes()
    except OSError as exc:
        raise fail(p, exc.strerror or str(exc)) from None
    glb_bin, others = None, []
    if raw[:4] == GLB_MAGIC:
        json_bytes, glb_bin, others = parse_glb(raw, p)
        kind = "glb"
    elif ext == ".glb":
        raise fail(p, "not a GLB file (bad magic)")
    else:
        json_bytes, kind = raw, "gltf"
    try:
        text = json_bytes.decode("utf-8-sig")
        doc = json.loads(text)
    except (UnicodeDecodeError, ValueError) as exc:
        raise fail(p, f"the JSON is invalid ({str(exc)[:80]})") from None
    if not isinstance(doc, dict):
        raise fail(p, "the JSON document is not an object")
    version = str((doc.get("asset") or {}).get("version", ""))
    if not version.startswith("2."):
        raise fail(p, f"asset version {version!r} is not glTF 2.x")
    for ext_name in doc.get("extensionsRequired") or []:
        if ext_name in UNSUPPORTED_EXTENSIONS:
            raise MeshError(f"{p}: {UNSUPPORTED_EXTENSIONS[ext_name]} ({ext_name}) are not "
                            "supported; decompress the file first (e.g. gltf-transform)")
    for key in ("meshes", "accessors", "bufferViews", "buffers", "nodes"):
        if not isinstance(doc.get(key, []), list):
            raise fail(p, f"field {key!r} is not a list")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = pygltflib.GLTF2.from_json(text, infer_missing=True)
    except Exception as exc:  # noqa: BLE001 - pygltflib raises anything on bad JSON
        raise fail(p, f"pygltflib cannot parse the document ({type(exc).__name__})") from None
    scene = GltfScene(p, kind, doc, model, [], [], glb_bin, others)
    scene.instances = _instances(doc, p)
    for mi, mesh in enumerate(doc.get("meshes") or []):
        prims = mesh.get("primitives") if isinstance(mesh, dict) else None
        if not isinstance(prims, list):
            raise fail(p, f"mesh {mi} has no primitives list")
        for pi, prim in enumerate(prims):
            pid = (mi, pi)
            for ext_name in prim.get("extensions") or {}:
                if ext_name in UNSUPPORTED_EXTENSIONS:
                    raise MeshError(f"{p}: {UNSUPPORTED_EXTENSIONS[ext_name]} ({ext_name}) "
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
                raise fail(p, f"primitive {pid}: POSITION must be a VEC3 accessor")
            V = _read_accessor(scene, pos)
            if not np.all(np.isfinite(V)):
                raise fail(p, f"primitive {pid}: NaN or infinite positions")
            if prim.get("indices") is None:
                idx = np.arange(len(V), dtype=np.int64)
            else:
                ia = doc["accessors"][prim["indices"]] if isinstance(prim["indices"], int) \
                    and 0 <= prim["indices"] < len(doc["accessors"]) else None
                if ia is None or ia.get("type") != "SCALAR" or ia.get("componentType") not in (
                        5121, 5123, 5125):
                    raise fail(p, f"primitive {pid}: indices must be an unsigned SCALAR "
                                   "accessor")
                idx = _read_accessor(scene, prim["indices"]).ravel().astype(np.int64)
                if len(idx) and idx.max() >= len(V):
                    raise fail(p, f"primitive {pid}: index {int(idx.max())} >= vertex count "
                                   f"{len(V)}")
            F = _triangles(mode, idx, p, pid)
            scene.primitives.append(GltfPrimitive(pid, mesh.get("name"), V, F, pos,
                                                  prim.get("material")))
    return scene


def load_gltf_mesh(path: str | os.PathLike, *, weld: bool = False, raw: bytes | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle of the default scene as one mesh, node transforms applied.

    For verifying a suspect (which is registered onto the original anyway). Each mesh is
    taken once per node instancing it; a file without scenes takes every mesh once, at
    the identity. A mirroring transform (negative determinant) flips the triangles'
    winding back. weld: merge coincident vertices (``meshmark.welding.weld``, exact) —
    the seam copies glTF makes. raw: the file's bytes, when already read.

    Returns ``(V (m, 3) float64 world frame, F (t, 3) int64)``.
    """
    scene = read_gltf(path, raw=raw)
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
        raise fail(scene.path, "the scene has no triangle mesh")
    V, F = np.vstack(Vs), np.vstack(Fs)
    if weld:
        from ..welding import weld as _weld

        V, F, _ = _weld(V, F)
    return V, F



def read_for_table(raw: bytes, path: Path) -> LoadedMesh:
    """The loader table's reader (``meshmark.formats.FORMATS['glb'|'gltf']``): the whole
    default scene in the world frame, welded (``load_gltf_mesh(path, weld=True)``) — the
    view a suspect is verified in. Not patchable: a glTF is written back by
    ``meshmark.formats.gltf_write.write_gltf_like`` from ``read_gltf``'s scene."""
    V, F = load_gltf_mesh(path, weld=True, raw=raw)
    return LoadedMesh(V, F, path, path.suffix.lower().lstrip("."), np.dtype(np.float32),
                      int(len(F)), None, None)
