"""The ``attack`` sub-command of the ``meshmark`` command line (SPEC §5).

    meshmark attack NAME INPUT OUTPUT [--level X] [--seed N] [--force]

Reads INPUT, applies attack NAME (any of :func:`meshlab_filters.attacks.attack_names`)
at ``--level`` (default: the attack's middle benchmark level) with ``--seed``, and
writes OUTPUT atomically. Pair levels are written "a,b" (e.g. ``--level 7,10``).
``meshmark attack list`` prints every attack with its unit and levels.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from meshlab_filters.cli.options import parse_seed
from meshmark import formats
from meshmark.errors import MeshmarkError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``attack`` sub-command to the ``meshmark`` parser."""
    p = subparsers.add_parser(
        "attack",
        help="apply a benchmark attack to a mesh ('meshmark attack list' lists them)",
        description="Apply one of the attacks of SPEC §4 to a mesh and write the result.",
    )
    p.add_argument("name", metavar="NAME", help="attack name, or 'list' to list them")
    p.add_argument("input", metavar="INPUT", nargs="?", help="mesh to attack")
    p.add_argument("output", metavar="OUTPUT", nargs="?", help="attacked mesh to write")
    p.add_argument("--level", default=None,
                   help="attack strength (unit depends on the attack; pairs as 'a,b'; "
                        "default: the attack's middle benchmark level)")
    p.add_argument("--seed", type=parse_seed, default=0, help="random seed (default 0)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(func=handler)


def _listing() -> str:
    """One line per attack, for exactly the names an unknown-name error lists."""
    from meshlab_filters.attacks import ALL_ATTACKS, attack_names

    lines = []
    for name in attack_names():
        spec = ALL_ATTACKS[name]
        shown = ", ".join("–" if x is None else str(x) for x in spec.levels)
        lines.append(f"{name:22s} {spec.unit:38s} {shown}   ({spec.description})")
    return "\n".join(lines)


def handler(args: argparse.Namespace) -> int:
    """Run ``meshmark attack``; returns the exit code (errors raise MeshmarkError)."""
    if args.name == "list":
        print(_listing())
        return 0
    if args.input is None or args.output is None:
        raise MeshmarkError("attack needs NAME INPUT OUTPUT")
    # pymeshlab is imported here, not when the parser is built (``meshmark --help``)
    from meshlab_filters.attacks import parse_level, run_attack

    level = parse_level(args.name, args.level)  # unknown names fail here, before any I/O
    src, out = Path(args.input), Path(args.output)
    if not src.exists():
        raise MeshmarkError(f"cannot read {src}: no such file")
    if out.exists() and out.resolve() == src.resolve() and not args.force:
        raise MeshmarkError(f"{out} is the input mesh; refusing to overwrite it (use --force)")
    if out.exists() and not args.force:
        raise MeshmarkError(f"{out} already exists; use --force to overwrite it")
    if str(out.parent) not in ("", ".") and not out.parent.is_dir():
        raise MeshmarkError(f"cannot write {out}: folder {out.parent} does not exist")
    formats.check_writable(out)  # USD is read, never written: refuse before the work

    from meshlab_filters.io import load_mesh, save_mesh

    mesh = load_mesh(src)
    V, F = run_attack(args.name, mesh.V, mesh.F, level=level, seed=args.seed)
    save_mesh(V, F, out, force=args.force)
    print(f"{args.name} ({'default level' if level is None else f'level {args.level}'}, "
          f"seed {args.seed}): {src} -> {out} ({len(V)} vertices, {len(F)} faces)")
    return 0
