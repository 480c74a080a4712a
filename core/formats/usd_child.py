"""The USD reading that runs in a child process (``meshmark.formats.usd`` starts it).

Run as ``python usd_child.py FILE MAX_BYTES``: opens FILE with Pixar's ``pxr`` (PyPI
``usd-core``), and writes to stdout one ``.npz`` holding, for every Mesh prim that is
drawn, its raw arrays and world matrix; nothing else is checked or triangulated here
(``meshmark.formats.usd`` does that in the parent). A refusal is exit 1 with one line on
stderr prefixed ``REFUSED: ``; anything the USD library prints (warnings) is discarded by
the parent. The file imports neither meshmark nor anything but ``pxr``, numpy and the
standard library, so that it runs by path in any interpreter that has them.

Why a child process: usd-core parses in C++, and a hostile file can crash it — measured
with usd-core 26.11, a ``.usda`` whose layer metadata nests 100,000 dictionaries kills
the interpreter with SIGSEGV. In a child, a crash or a hang is one line and exit 2 of
the command, and the time is bounded (``meshmark.formats.usd.USD_TIMEOUT_S``).

Composition dependencies (sublayers, references, payloads) are followed only when they
are relative paths that stay in FILE's folder (or inside FILE's ``.usdz`` package), name
regular files, and keep the total within MAX_BYTES; anything else — an absolute path,
a URL or resolver scheme, ``../``, a missing file, a device or FIFO — is refused before
the stage is composed, so the mesh verified is never silently partial.
"""

from __future__ import annotations

import io
import json
import os
import re
import stat
import sys
from pathlib import Path
from typing import Any

#: Most layers (the file and its dependencies) one read may open.
MAX_LAYERS = 256
#: Mesh prims of these purposes are read; ``proxy`` (a stand-in for the render mesh) and
#: ``guide`` (helpers) are not the asset's surface.
PURPOSES = ("default", "render")

_ERROR = re.compile(r"Error in '[^']*' at line \d+ in file [^:]* : '(.*?)'\s*"
                    r"(?=\n\s*Error in|\Z)", re.DOTALL)
_NAMESPACE = re.compile(r"pxrInternal_v[\d_]+__pxrReserved__::")


class Refused(Exception):
    """A file this reader will not read; the message is the reason, one line."""


def usd_message(exc: BaseException) -> str:
    """The first human message of a ``pxr.Tf.ErrorException`` (or the exception text)."""
    text = str(exc)
    found = _ERROR.findall(text)
    message = " ".join((found[0] if found else text).split())
    return _NAMESPACE.sub("", message)[:300]


def _inside(child: Path, folder: Path) -> bool:
    try:
        child.relative_to(folder)
    except ValueError:
        return False
    return True


def check_dependencies(root: Any, path: Path, max_bytes: int) -> list[Any]:
    """Open every layer ``root`` composes (sublayers, references, payloads) under the
    rules of the module docstring; returns them (kept open while the stage is built, so
    it uses these very layers). Raises ``Refused``."""
    from pxr import Sdf

    folder = path.resolve().parent
    # a .usdz (the file or one it refers to) is a package: its own layers are inside it
    packages = ([root.identifier + "[", str(path.resolve()) + "["]
                if path.suffix.lower() == ".usdz" else [])
    layers, seen, total = [root], {root.identifier}, path.stat().st_size
    queue = [root]
    while queue:
        layer = queue.pop(0)
        for asset in layer.GetCompositionAssetDependencies():
            if not asset:
                continue  # an internal reference (@@ or none): a prim of the same layer
            anchored = layer.ComputeAbsolutePath(asset)
            if any(anchored.startswith(p) for p in packages):
                pass  # inside a .usdz: bounded by the package itself
            else:
                if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", asset) or os.path.isabs(asset) \
                        or "[" in asset:
                    raise Refused(f"it refers to @{asset}@: only relative paths inside the "
                                  "file's folder are followed (no absolute path, URL or "
                                  "resolver scheme)")
                target = Path(anchored)
                if not _inside(target.resolve(), folder):
                    raise Refused(f"it refers to @{asset}@, outside the file's folder")
                try:
                    st = target.stat()
                except OSError:
                    raise Refused(f"it refers to @{asset}@, which does not exist") from None
                if not stat.S_ISREG(st.st_mode):
                    raise Refused(f"it refers to @{asset}@, which is not a regular file")
                total += st.st_size
                if total > max_bytes:
                    raise Refused(f"the file and the layers it refers to exceed the limit "
                                  f"of {max_bytes:,} bytes")
                if target.suffix.lower() == ".usdz":
                    packages += [anchored + "[", str(target.resolve()) + "["]
            if anchored in seen:
                continue
            seen.add(anchored)
            if len(seen) > MAX_LAYERS:
                raise Refused(f"it composes more than {MAX_LAYERS} layers")
            try:
                dep = Sdf.Layer.FindOrOpen(anchored)
            except Exception as exc:  # noqa: BLE001 - pxr raises Tf.ErrorException
                raise Refused(f"cannot open the layer @{asset}@ it refers to: "
                              f"{usd_message(exc)}") from None
            if dep is None:
                raise Refused(f"cannot open the layer @{asset}@ it refers to")
            layers.append(dep)
            queue.append(dep)
    return layers


def read_meshes(path: Path, max_bytes: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """(arrays for ``np.savez``, manifest) of every drawn Mesh prim of the stage."""
    import numpy as np
    from pxr import Sdf, Usd, UsdGeom

    try:
        root = Sdf.Layer.FindOrOpen(str(path))
    except Exception as exc:  # noqa: BLE001
        raise Refused(f"not a readable USD file ({usd_message(exc)})") from None
    if root is None:
        raise Refused("not a readable USD file (neither USD text nor a USD crate)")
    layers = check_dependencies(root, path, max_bytes)
    try:
        stage = Usd.Stage.Open(root, Usd.Stage.LoadAll)
    except Exception as exc:  # noqa: BLE001
        raise Refused(f"cannot compose the stage ({usd_message(exc)})") from None
    errors = stage.GetCompositionErrors()
    if errors:
        raise Refused(f"composition error: {' '.join(str(errors[0]).split())[:300]}")
    time = Usd.TimeCode.EarliestTime()
    cache = UsdGeom.XformCache(time)
    arrays: dict[str, Any] = {}
    meshes: list[dict[str, Any]] = []
    skipped: dict[str, int] = {}
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(),
                            Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        if prim.HasAuthoredMetadata("clips"):
            # value clips open further layers lazily, outside the dependency check above
            raise Refused(f"prim {prim.GetPath()} uses value clips, which are not read")
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()  # its prototypes are drawn only through the instancer
            key = "PointInstancer (not expanded)"
            skipped[key] = skipped.get(key, 0) + 1
            continue
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        img = UsdGeom.Imageable(prim)
        if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            skipped["invisible"] = skipped.get("invisible", 0) + 1
            continue
        if img.ComputePurpose() not in PURPOSES:
            skipped["proxy or guide purpose"] = skipped.get("proxy or guide purpose", 0) + 1
            continue
        points = mesh.GetPointsAttr().Get(time)
        counts = mesh.GetFaceVertexCountsAttr().Get(time)
        indices = mesh.GetFaceVertexIndicesAttr().Get(time)
        if points is None or counts is None or indices is None:
            skipped["without points or faces"] = skipped.get("without points or faces", 0) + 1
            continue
        holes = mesh.GetHoleIndicesAttr().Get(time)
        k = len(meshes)
        try:
            P = np.asarray(points)
            ints = [np.asarray(a if a is not None else [], dtype=None)
                    for a in (counts, indices, holes)]
            if P.ndim != 2 or P.shape[1] != 3 or P.dtype.kind != "f":
                raise ValueError(f"points are {P.dtype} of shape {P.shape}, not 3-vectors")
            if any(a.ndim != 1 or (a.size and a.dtype.kind not in "iu") for a in ints):
                raise ValueError("face counts, indices or holes are not integer lists")
            arrays[f"points{k}"] = P.astype(np.float64)
            for name, a in zip(("counts", "indices", "holes"), ints, strict=True):
                arrays[f"{name}{k}"] = a.astype(np.int64)
            # Gf.Matrix4d acts on row vectors (p' = p M): stored transposed, to act on columns
            arrays[f"matrix{k}"] = np.asarray(cache.GetLocalToWorldTransform(prim),
                                              dtype=np.float64).reshape(4, 4).T
        except (TypeError, ValueError) as exc:
            raise Refused(f"mesh {prim.GetPath()} has malformed arrays ({exc})") from None
        meshes.append({"path": str(prim.GetPath()),
                       "left_handed": mesh.GetOrientationAttr().Get(time) == "leftHanded"})
    manifest = {"meshes": meshes, "skipped": skipped,
                "meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
                "up_axis": str(UsdGeom.GetStageUpAxis(stage)), "layers": len(layers)}
    return arrays, manifest


def main(argv: list[str]) -> int:
    """Child entry point: the ``.npz`` on stdout, exit 0; a refusal, exit 1."""
    try:
        path, max_bytes = Path(argv[0]), int(argv[1])
        try:
            import numpy as np
            import pxr  # noqa: F401
        except ImportError:
            raise Refused("reading USD needs usd-core: pip install usd-core") from None
        arrays, manifest = read_meshes(path, max_bytes)
    except Refused as exc:
        print(f"REFUSED: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
    buf = io.BytesIO()
    np.savez(buf, manifest=np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8),
             **arrays)
    sys.stdout.buffer.write(buf.getvalue())
    sys.stdout.buffer.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
