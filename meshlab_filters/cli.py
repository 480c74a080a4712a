"""The ``meshmark`` command line (SPEC §5).

    meshmark embed ORIGINAL OUTPUT --key KEY.json [--seed N] [--bits K | --message TEXT]
                   [--strength S | --max-mrms X] [--patch-size N] [--band F] [--scheme S]
    meshmark verify ORIGINAL SUSPECT --key KEY.json [--threshold 0.8] [--json]
    meshmark attack NAME INPUT OUTPUT [--level X] [--seed N]
    meshmark demo

Exit codes: 0 success (verify: watermark present), 1 verify: absent, 2 any error. Every
error a user can cause is one line on stderr, no traceback, and no partial output.
"""

from __future__ import annotations

import argparse
import importlib
import json
import secrets
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import meshmark
from meshmark.errors import MeshmarkError

# Sub-command modules that register themselves (see docs/CONTRACTS.md).
PLUGINS = ("meshlab_filters.cli_attack", "meshlab_filters.cli_registry",
           "meshlab_filters.cli_bench", "meshlab_filters.cli_batch")


class Progress:
    """A one-line progress display on stderr, shown only on a terminal."""

    def __init__(self, label: str, enabled: bool | None = None) -> None:
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        width = 30
        filled = int(width * done / max(total, 1))
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                         f"{done}/{total} sub-meshes")
        if done >= total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def parse_seed(value: str) -> int:
    """argparse type of every --seed: an integer in [0, 2**63)."""
    try:
        seed = int(value, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer, got {value!r}") from None
    if not 0 <= seed < 2**63:
        raise argparse.ArgumentTypeError("seed must be in [0, 2**63)")
    return seed


def _positive(kind: Callable[[str], Any], *, zero: bool = False) -> Callable[[str], Any]:
    """argparse type: a number > 0 (or ≥ 0 with ``zero``), finite."""
    def parse(value: str) -> Any:
        try:
            x = kind(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {value!r}") from None
        if not (x >= 0 if zero else x > 0) or x == float("inf"):
            wanted = "a number >= 0" if zero else "a positive number"
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {value!r}")
        return x

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meshmark",
        description="Robust, invisible ownership watermarks for 3D triangle meshes.",
    )
    parser.add_argument("--version", action="version", version=f"meshmark {meshmark.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("embed", help="watermark a mesh and write its secret key")
    p.add_argument("original", help="mesh to watermark (any format pymeshlab reads)")
    p.add_argument("output", help="watermarked mesh to write (same format as ORIGINAL)")
    p.add_argument("--key", required=True, help="secret key file to write (JSON)")
    p.add_argument("--seed", type=parse_seed, default=None,
                   help="secret seed (default: a fresh random one, stored in the key)")
    payload = p.add_mutually_exclusive_group()
    payload.add_argument("--bits", type=_positive(int), default=meshmark.DEFAULT_BITS,
                         help=f"watermark length k (default {meshmark.DEFAULT_BITS})")
    payload.add_argument("--message", help="text payload (owner id, …), error-protected")
    level = p.add_mutually_exclusive_group()
    level.add_argument("--strength", type=_positive(float), default=None,
                       help="strength as a fraction of the bounding-box diagonal "
                            f"(default {meshmark.DEFAULT_STRENGTH})")
    level.add_argument("--max-mrms", type=_positive(float), default=None,
                       help="choose the strongest watermark whose MRMS (%% of the bbox "
                            "diagonal) stays within this budget, e.g. 0.02")
    p.add_argument("--patch-size", type=_positive(int), default=meshmark.DEFAULT_PATCH_SIZE,
                   help=f"vertices per sub-mesh (default {meshmark.DEFAULT_PATCH_SIZE})")
    p.add_argument("--band", type=_positive(float), default=meshmark.DEFAULT_BAND,
                   help=f"low-frequency fraction of each spectrum that carries the mark "
                        f"(default {meshmark.DEFAULT_BAND})")
    p.add_argument("--scheme", choices=["meshmark", "paper", "ohbuchi", "cayre"],
                   default=meshmark.DEFAULT_SCHEME, help="watermarking scheme")
    p.add_argument("--adaptive", action="store_true",
                   help="adaptive strength per sub-mesh from the diffusion measure (paper §4.2)")
    p.add_argument("--tangent", type=_positive(float, zero=True), default=None,
                   help="meshmark scheme: RMS of the displacement along the surface relative "
                        f"to the normal one (default {meshmark.DEFAULT_TANGENT:.3g}; 0 keeps "
                        "the mark purely normal, e.g. for textured models)")
    p.add_argument("--force", action="store_true", help="overwrite existing output/key files")
    p.add_argument("--register", action="store_true",
                   help="also store the original and its key in the owner registry")
    p.add_argument("--registry", default=None,
                   help="registry folder for --register (default: the per-user registry)")
    p.add_argument("--quiet", action="store_true", help="print nothing on success")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_embed)

    p = sub.add_parser("verify", help="check a suspect mesh for the key's watermark "
                                      "(exit 0 present, 1 absent, 2 error)")
    p.add_argument("meshes", nargs="+", metavar="MESH",
                   help="ORIGINAL SUSPECT (or only SUSPECT with --registry)")
    p.add_argument("--key", help="secret key file (JSON) of ORIGINAL")
    p.add_argument("--threshold", type=float, default=0.8,
                   help="correlation threshold for 'present' (default 0.8)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--registry", default=None,
                   help="identify the original in this registry (no ORIGINAL/--key needed)")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("demo", help="watermark the cow that pymeshlab ships, attack it, "
                                    "verify, and print a table")
    p.add_argument("--out", default=None, help="folder for the demo's files (default: temp)")
    p.add_argument("--seed", type=parse_seed, default=2009)
    p.set_defaults(func=cmd_demo)

    for name in PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def cmd_embed(args: argparse.Namespace) -> int:
    from meshlab_filters.io import load_mesh, save_mesh_like

    out, key_path = Path(args.output), Path(args.key)
    src = Path(args.original)
    for target in (out, key_path):
        _check_target(target, args.force, protect=src)
    if out.resolve() == key_path.resolve():
        raise MeshmarkError("OUTPUT and --key must be different files")
    mesh = load_mesh(src)
    seed = args.seed if args.seed is not None else secrets.randbelow(2**31)
    options = dict(seed=seed, bits=args.bits, message=args.message, patch_size=args.patch_size,
                   band=args.band, scheme=args.scheme, adaptive=args.adaptive or None,
                   tangent=args.tangent)
    progress = Progress("embedding", enabled=None if not args.quiet else False)
    achieved = None
    if args.max_mrms is not None:
        from meshlab_filters.budget import embed_within_budget

        V_w, key, achieved = embed_within_budget(mesh.V, mesh.F, args.max_mrms,
                                                 progress=progress, **options)
    else:
        strength = args.strength if args.strength is not None else meshmark.DEFAULT_STRENGTH
        V_w, key = meshmark.embed(mesh.V, mesh.F, strength=strength, progress=progress,
                                  **options)
    key.save(key_path, force=args.force)
    try:
        save_mesh_like(mesh, V_w, out, force=args.force)
    except BaseException:
        key_path.unlink(missing_ok=True)  # no half result: the key alone is useless
        raise
    entry = None
    if args.register:
        from meshlab_filters.cli_registry import register_after_embed

        entry = register_after_embed(src, key_path, args.registry)
    summary = {"output": str(out), "key": str(key_path), "scheme": key.scheme,
               "bits": key.bits, "strength": key.strength, "alpha": key.alpha,
               "patches": key.n_patches, "mrms": achieved, "registered": entry}
    if args.json:
        print(json.dumps(summary))
    elif not args.quiet:
        extra = f", MRMS {achieved:.4f} %" if achieved is not None else ""
        print(f"watermarked {src} -> {out} ({key.bits} bits, scheme {key.scheme}, "
              f"{key.n_patches} sub-meshes, strength {key.strength:.3g}{extra}); "
              f"key: {key_path} — keep it and the original safe")
        if entry is not None:
            print(f"registered as {entry.get('id')}")
    return 0


def _check_target(target: Path, force: bool, protect: Path) -> None:
    """Fail before any work if ``target`` cannot or must not be written."""
    if not target.parent.exists() and str(target.parent) not in ("", "."):
        raise MeshmarkError(f"cannot write {target}: folder {target.parent} does not exist")
    if protect.exists() and target.exists() and target.resolve() == protect.resolve():
        if not force:
            raise MeshmarkError(f"{target} is the input mesh; refusing to overwrite it "
                                "(use --force)")
    elif target.exists() and not force:
        raise MeshmarkError(f"{target} already exists; use --force to overwrite it")


def cmd_verify(args: argparse.Namespace) -> int:
    from meshlab_filters.io import load_mesh

    if args.registry is not None:
        if len(args.meshes) != 1:
            raise MeshmarkError("with --registry give only the SUSPECT mesh")
        from meshlab_filters.cli_registry import identify_and_verify

        entry, result, tried = identify_and_verify(args.meshes[0], args.registry,
                                                   threshold=args.threshold)
        return _report_verify(args, result, extra={"original": entry, "tried": tried})
    if len(args.meshes) != 2 or args.key is None:
        raise MeshmarkError("verify needs ORIGINAL SUSPECT --key KEY (or SUSPECT --registry DIR)")
    key = meshmark.Key.load(args.key)
    original = load_mesh(args.meshes[0])
    suspect = load_mesh(args.meshes[1])
    result = meshmark.verify(original.V, original.F, suspect.V, suspect.F, key,
                             threshold=args.threshold,
                             progress=Progress("verifying", enabled=None if not args.json
                                               else False))
    return _report_verify(args, result)


def _report_verify(args: argparse.Namespace, result: Any, extra: dict | None = None) -> int:
    if result is None:
        doc = {"present": False, "correlation": 0.0, "threshold": args.threshold,
               "bits": 0, "bit_errors": 0, "false_positive_probability": 1.0, "message": None}
    else:
        doc = result.to_dict()
    if extra:
        doc.update(extra)
    if args.json:
        print(json.dumps(doc))
    else:
        verdict = "PRESENT" if doc["present"] else "absent"
        line = (f"watermark {verdict}: correlation {doc['correlation']:.4f} "
                f"(threshold {doc['threshold']}), {doc['bit_errors']}/{doc['bits']} bit errors, "
                f"false-positive probability {doc['false_positive_probability']:.3g}")
        if doc.get("message") is not None:
            line += f", message {doc['message']!r}"
        if extra and extra.get("original"):
            line += f", original: {extra['original']}"
        print(line)
    return 0 if doc["present"] else 1


def cmd_demo(args: argparse.Namespace) -> int:
    from meshlab_filters.demo import run_demo

    return run_demo(out=args.out, seed=args.seed)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except MeshmarkError as exc:
        print(f"meshmark: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("meshmark: interrupted", file=sys.stderr)
        return 2
    except MemoryError:
        print("meshmark: error: out of memory (try a smaller --patch-size)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
