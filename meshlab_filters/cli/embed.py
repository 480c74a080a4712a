"""``meshmark embed ORIGINAL OUTPUT --key KEY``: the embed use case with files.

A scene format (``.gltf``/``.glb``, ``meshmark.formats.Format.scene``) goes through its own
use case, ``meshmark.usecases_gltf.embed_gltf`` (positions patched, everything else kept,
one key per glTF mesh). Either way the distortion the mark caused is measured against the
original (``meshmark.report.embed_distortion``: MRMS and MSDM2) and printed, and
``--preview`` renders its heat map.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from meshlab_filters.cli.options import Progress, checked, parse_seed, positive
from meshmark import defaults, params
from meshmark.errors import InputError
from meshmark.files import check_target

#: What ``embed`` writes (``meshmark.formats.mesh_writer_like``, ``embed_gltf``).
OUTPUT_HELP = (
    "watermarked mesh to write. Its format follows OUTPUT's extension, not ORIGINAL's. "
    "Same extension as an OBJ, OFF or PLY ORIGINAL: the original file with only the vertex "
    "positions changed (polygons, UVs, normals, colours, comments and a binary PLY's "
    "float32/float64 storage kept). Another extension: a new triangle mesh with nothing "
    "but positions and triangles (polygons fan-triangulated) - .obj or .off as text with "
    "exact float64 coordinates, .ply as binary little-endian PLY with float64 "
    "coordinates (so OFF in, OUTPUT.ply out gives a binary PLY), any other extension "
    "(.stl, ...) written by pymeshlab; a format read through pymeshlab (STL, ...) is "
    "rewritten that way even with the same extension. A .glb ORIGINAL is written only "
    "as .glb, a .gltf only as .gltf, everything but the positions kept. USD is never "
    "written")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("embed", help="watermark a mesh and write its secret key")
    p.add_argument("original", help="mesh to watermark: OBJ, OFF, PLY, glTF (.gltf/.glb), "
                                    "USD (.usd/.usda/.usdc/.usdz, read only; needs usd-core), "
                                    "or any format pymeshlab reads")
    p.add_argument("output", help=OUTPUT_HELP)
    p.add_argument("--key", required=True, help="secret key file to write (JSON)")
    p.add_argument("--seed", type=parse_seed, default=None,
                   help="secret seed (default: a fresh random one, stored in the key)")
    payload = p.add_mutually_exclusive_group()
    # Defaults None: the library then adapts them to a small mesh's capacity (and says so).
    payload.add_argument("--bits", type=checked(params.check_bits), default=None,
                         help=f"watermark length k, {defaults.BITS_RANGE[0]}.."
                              f"{defaults.BITS_RANGE[1]} (default {defaults.DEFAULT_BITS}, "
                              "fewer on a mesh too small for them)")
    payload.add_argument("--message", type=checked(params.check_message),
                         help="text payload (owner id, …), error-protected, at most "
                              "255 bytes of UTF-8")
    level = p.add_mutually_exclusive_group()
    level.add_argument("--strength", type=checked(params.check_strength), default=None,
                       help="strength as a fraction of the bounding-box diagonal, "
                            f"{defaults.STRENGTH_RANGE[0]:g}..{defaults.STRENGTH_RANGE[1]:g} "
                            f"(default {defaults.DEFAULT_STRENGTH})")
    level.add_argument("--max-mrms", type=checked(params.check_max_mrms), default=None,
                       help="choose the strongest watermark whose MRMS (%% of the bbox "
                            "diagonal) stays within this budget, e.g. 0.02 "
                            f"({defaults.MAX_MRMS_RANGE[0]:g}..{defaults.MAX_MRMS_RANGE[1]:g})")
    p.add_argument("--patch-size", type=checked(params.check_patch_size),
                   default=defaults.DEFAULT_PATCH_SIZE,
                   help=f"vertices per sub-mesh, {defaults.PATCH_SIZE_RANGE[0]}.."
                        f"{defaults.PATCH_SIZE_RANGE[1]} "
                        f"(default {defaults.DEFAULT_PATCH_SIZE})")
    p.add_argument("--band", type=checked(params.check_band), default=None,
                   help=f"low-frequency fraction of each spectrum that carries the mark "
                        f"(default {defaults.DEFAULT_BAND}, widened up to "
                        f"{defaults.MAX_AUTO_BAND} on a small mesh)")
    p.add_argument("--scheme", choices=defaults.SCHEME_NAMES, default=defaults.DEFAULT_SCHEME,
                   help="watermarking scheme")
    p.add_argument("--adaptive", action="store_true",
                   help="adaptive strength per sub-mesh from the diffusion measure (paper §4.2)")
    p.add_argument("--tangent", type=checked(params.check_tangent), default=None,
                   help="meshmark scheme: RMS of the displacement along the surface relative "
                        f"to the normal one (default {defaults.DEFAULT_TANGENT:.3g}; 0 keeps "
                        "the mark purely normal, e.g. for textured models; at most "
                        f"{defaults.TANGENT_RANGE[1]:g})")
    p.add_argument("--force", action="store_true", help="overwrite existing output/key files")
    p.add_argument("--register", action="store_true",
                   help="also store the original and its key in the owner registry")
    p.add_argument("--registry", default=None,
                   help="registry folder for --register (default: the per-user registry)")
    p.add_argument("--jobs", type=positive(int), default=None,
                   help="threads for the per-sub-mesh eigen-solves (default: all cores; the "
                        "result is the same for every value)")
    p.add_argument("--preview", metavar="PNG", default=None,
                   help="also write a heat map of where the mark moved the surface (PNG)")
    p.add_argument("--quiet", action="store_true",
                   help="print nothing on success (and skip measuring the distortion)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_embed)


def _options(args: argparse.Namespace) -> dict[str, Any]:
    """The embed options common to both use cases."""
    return dict(bits=args.bits, message=args.message, patch_size=args.patch_size,
                band=args.band, scheme=args.scheme, adaptive=args.adaptive or None,
                tangent=args.tangent)


def _shown(args: argparse.Namespace) -> bool:
    """Whether the distortion is printed (``--quiet`` without ``--json`` prints nothing)."""
    return args.json or not args.quiet


def _distortion_words(d: dict[str, Any]) -> str:
    msdm2 = (f"MSDM2 {d['msdm2']:.4f}" if d["msdm2"] is not None
             else f"MSDM2 skipped ({d['msdm2_skipped']})")
    return f"MRMS {d['mrms_percent']:.4f} %, {msdm2}"


def cmd_embed(args: argparse.Namespace) -> int:
    from meshmark import formats

    out, key_path, src = Path(args.output), Path(args.key), Path(args.original)
    targets = [out, key_path] + ([Path(args.preview)] if args.preview else [])
    for target in targets:  # before reading the mesh
        check_target(target, force=args.force, protect=[src])
    formats.check_writable(out)  # a read-only format (USD) fails before the work
    if args.preview:
        from meshmark.report import require

        require("matplotlib")
    if formats.is_scene(src):
        return _embed_scene(args, src, out, key_path)
    return _embed_mesh(args, src, out, key_path)


def _embed_mesh(args: argparse.Namespace, src: Path, out: Path, key_path: Path) -> int:
    from meshlab_filters.io import PYMESHLAB, load_mesh
    from meshmark import formats
    from meshmark.report import embed_distortion
    from meshmark.usecases import Output, embed_and_save
    from meshmark.watermark import Capacity

    mesh = load_mesh(src)
    budget = None
    if args.max_mrms is not None:
        from meshlab_filters.budget import mrms_budget

        budget = mrms_budget(args.max_mrms)
    after = None
    if args.register:
        from meshlab_filters.cli.registry import register_after_embed

        def after(_outcome: Any) -> dict[str, Any]:
            return register_after_embed(src, key_path, args.registry)

    outputs = [Output(out, lambda V_w: formats.mesh_writer_like(mesh, V_w, out,
                                                                fallback=PYMESHLAB))]
    if args.preview:
        from meshmark.report import preview_png

        def preview(V_w: Any) -> Any:
            data = preview_png(mesh.V, mesh.F, np.linalg.norm(V_w - mesh.V, axis=1))
            return lambda tmp: tmp.write_bytes(data)

        # one of the embed's outputs: written with the mesh and the key, all or nothing
        outputs.append(Output(Path(args.preview), preview))
    outcome = embed_and_save(
        mesh.V, mesh.F, key_path=key_path, outputs=outputs,
        strength=args.strength, budget=budget, force=args.force, protect=[src], after=after,
        progress=Progress("embedding", enabled=None if not args.quiet else False),
        seed=args.seed, jobs=args.jobs, **_options(args))
    key, achieved, entry = outcome.key, outcome.distortion, outcome.after
    # measured only when shown: it costs about as much as the embedding itself
    distortion = embed_distortion(mesh.V, outcome.V_w, mesh.F) if _shown(args) else None
    capacity = key.extra.get("capacity")
    note = Capacity(**capacity).note() if capacity else ""
    summary = {"output": str(out), "key": str(key_path), "scheme": key.scheme,
               "bits": key.bits, "band": key.band, "strength": key.strength,
               "alpha": key.alpha, "patches": key.n_patches, "mrms": achieved,
               "distortion": distortion, "preview": args.preview, "registered": entry,
               "capacity": capacity, "note": note or None}
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    elif not args.quiet:
        budget_words = (f" within --max-mrms (pymeshlab MRMS {achieved:.4f} %)"
                        if achieved is not None else "")
        print(f"watermarked {src} -> {out} ({key.bits} bits, scheme {key.scheme}, "
              f"{key.n_patches} sub-meshes, strength {key.strength:.3g}{budget_words}; "
              f"{_distortion_words(distortion)}); "
              f"key: {key_path} — keep it and the original safe")
        if note:
            print(note)
        if args.preview:
            print(f"preview: {args.preview}")
        if entry is not None:
            print(f"registered as {entry.get('id')}")
    return 0


def _embed_scene(args: argparse.Namespace, src: Path, out: Path, key_path: Path) -> int:
    """A .gltf/.glb: ``embed_gltf`` (mesh by mesh, one key per glTF mesh)."""
    from meshmark.report import embed_distortion, render_preview
    from meshmark.usecases_gltf import embed_gltf, gltf_displacement

    for option, given in (("--max-mrms", args.max_mrms is not None),
                          ("--register", args.register)):
        if given:  # both need one mesh array; a scene is marked mesh by mesh
            raise InputError(f"{option} is not available for a glTF scene ({src.name})")
    strength = {} if args.strength is None else {"strength": args.strength}
    info = embed_gltf(src, out, key_path, force=args.force, seed=args.seed, **strength,
                      **_options(args))
    # measured on what was written: the whole scene in the world frame, seams welded
    V, V_w, F = gltf_displacement(src, out)
    distortion = embed_distortion(V, V_w, F) if _shown(args) else None
    if args.preview:
        render_preview(args.preview, V, F, np.linalg.norm(V_w - V, axis=1), force=args.force)
    summary = {**info, "distortion": distortion, "preview": args.preview}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        keys = ", ".join(m["key"] for m in info["meshes"])
        print(f"watermarked {src} -> {out} ({len(info['meshes'])} of "
              f"{len(info['meshes']) + len(info['skipped'])} meshes marked; "
              f"{_distortion_words(distortion)}); key: {keys} — keep it and the original "
              "safe")
        for s in info["skipped"]:
            print(f"not marked: mesh {s['mesh']} ({s['name'] or 'unnamed'}): {s['reason']}")
        if args.preview:
            print(f"preview: {args.preview}")
    return 0
