"""The ``meshmark`` command line (SPEC §5): one module per command.

    meshmark embed ORIGINAL OUTPUT --key KEY.json [--seed N] [--bits K | --message TEXT]
                   [--strength S | --max-mrms X] [--patch-size N] [--band F] [--scheme S]
    meshmark verify ORIGINAL SUSPECT --key KEY.json [--threshold 0.8] [--json]
    meshmark attack NAME INPUT OUTPUT [--level X] [--seed N]
    meshmark register | list | remove | identify ...     (the owner registry)
    meshmark bench [--quick]
    meshmark demo

Each command module has ``register(subparsers)`` (adds its parser, sets ``func``) and
its handlers. Exit codes: 0 success (verify: watermark present), 1 verify: absent, 2 any
error. Every error a user can cause is one line on stderr, no traceback, and no partial
output.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from meshmark.errors import MeshmarkError
from meshmark.version import __version__

#: The command modules, in the order ``meshmark --help`` lists them.
COMMANDS = ("embed", "verify", "attack", "registry", "bench", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="meshmark",
        description="Robust, invisible ownership watermarks for 3D triangle meshes.",
    )
    parser.add_argument("--version", action="version", version=f"meshmark {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"meshlab_filters.cli.{name}").register(sub)
    return parser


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
