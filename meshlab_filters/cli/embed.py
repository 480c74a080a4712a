"""``meshmark embed ORIGINAL OUTPUT --key KEY``: the embed use case with files."""

from __future__ import annotations

import argparse
import json
import secrets
from pathlib import Path
from typing import Any

from meshlab_filters.cli.options import Progress, parse_seed, positive
from meshmark import defaults
from meshmark.files import check_target


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("embed", help="watermark a mesh and write its secret key")
    p.add_argument("original", help="mesh to watermark (any format pymeshlab reads)")
    p.add_argument("output", help="watermarked mesh to write (same format as ORIGINAL)")
    p.add_argument("--key", required=True, help="secret key file to write (JSON)")
    p.add_argument("--seed", type=parse_seed, default=None,
                   help="secret seed (default: a fresh random one, stored in the key)")
    payload = p.add_mutually_exclusive_group()
    # Defaults None: the library then adapts them to a small mesh's capacity (and says so).
    payload.add_argument("--bits", type=positive(int), default=None,
                         help=f"watermark length k (default {defaults.DEFAULT_BITS}, fewer "
                              "on a mesh too small for them)")
    payload.add_argument("--message", help="text payload (owner id, …), error-protected")
    level = p.add_mutually_exclusive_group()
    level.add_argument("--strength", type=positive(float), default=None,
                       help="strength as a fraction of the bounding-box diagonal "
                            f"(default {defaults.DEFAULT_STRENGTH})")
    level.add_argument("--max-mrms", type=positive(float), default=None,
                       help="choose the strongest watermark whose MRMS (%% of the bbox "
                            "diagonal) stays within this budget, e.g. 0.02")
    p.add_argument("--patch-size", type=positive(int), default=defaults.DEFAULT_PATCH_SIZE,
                   help=f"vertices per sub-mesh (default {defaults.DEFAULT_PATCH_SIZE})")
    p.add_argument("--band", type=positive(float), default=None,
                   help=f"low-frequency fraction of each spectrum that carries the mark "
                        f"(default {defaults.DEFAULT_BAND}, widened up to "
                        f"{defaults.MAX_AUTO_BAND} on a small mesh)")
    p.add_argument("--scheme", choices=defaults.SCHEME_NAMES, default=defaults.DEFAULT_SCHEME,
                   help="watermarking scheme")
    p.add_argument("--adaptive", action="store_true",
                   help="adaptive strength per sub-mesh from the diffusion measure (paper §4.2)")
    p.add_argument("--tangent", type=positive(float, zero=True), default=None,
                   help="meshmark scheme: RMS of the displacement along the surface relative "
                        f"to the normal one (default {defaults.DEFAULT_TANGENT:.3g}; 0 keeps "
                        "the mark purely normal, e.g. for textured models)")
    p.add_argument("--force", action="store_true", help="overwrite existing output/key files")
    p.add_argument("--register", action="store_true",
                   help="also store the original and its key in the owner registry")
    p.add_argument("--registry", default=None,
                   help="registry folder for --register (default: the per-user registry)")
    p.add_argument("--jobs", type=positive(int), default=None,
                   help="threads for the per-sub-mesh eigen-solves (default: all cores; the "
                        "result is the same for every value)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_embed)


def cmd_embed(args: argparse.Namespace) -> int:
    from meshlab_filters.io import PYMESHLAB, load_mesh
    from meshmark import formats
    from meshmark.usecases import Output, embed_and_save
    from meshmark.watermark import Capacity

    out, key_path, src = Path(args.output), Path(args.key), Path(args.original)
    for target in (out, key_path):  # before reading the mesh
        check_target(target, force=args.force, protect=[src])
    mesh = load_mesh(src)
    seed = args.seed if args.seed is not None else secrets.randbelow(2**31)
    budget = None
    if args.max_mrms is not None:
        from meshlab_filters.budget import mrms_budget

        budget = mrms_budget(args.max_mrms)
    after = None
    if args.register:
        from meshlab_filters.cli.registry import register_after_embed

        def after(_outcome: Any) -> dict[str, Any]:
            return register_after_embed(src, key_path, args.registry)

    outcome = embed_and_save(
        mesh.V, mesh.F, key_path=key_path,
        outputs=[Output(out, lambda V_w: formats.mesh_writer_like(mesh, V_w, out,
                                                                  fallback=PYMESHLAB))],
        strength=args.strength, budget=budget, force=args.force, protect=[src], after=after,
        progress=Progress("embedding", enabled=None if not args.quiet else False),
        seed=seed, bits=args.bits, message=args.message, patch_size=args.patch_size,
        band=args.band, scheme=args.scheme, adaptive=args.adaptive or None,
        tangent=args.tangent, jobs=args.jobs)
    key, achieved, entry = outcome.key, outcome.distortion, outcome.after
    capacity = key.extra.get("capacity")
    note = Capacity(**capacity).note() if capacity else ""
    summary = {"output": str(out), "key": str(key_path), "scheme": key.scheme,
               "bits": key.bits, "band": key.band, "strength": key.strength,
               "alpha": key.alpha, "patches": key.n_patches, "mrms": achieved,
               "registered": entry, "capacity": capacity, "note": note or None}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        extra = f", MRMS {achieved:.4f} %" if achieved is not None else ""
        print(f"watermarked {src} -> {out} ({key.bits} bits, scheme {key.scheme}, "
              f"{key.n_patches} sub-meshes, strength {key.strength:.3g}{extra}); "
              f"key: {key_path} — keep it and the original safe")
        if note:
            print(note)
        if entry is not None:
            print(f"registered as {entry.get('id')}")
    return 0
