"""The ``meshmark`` command line (SPEC §5): one module per command.

    meshmark embed ORIGINAL OUTPUT --key KEY.json [--seed N] [--bits K | --message TEXT]
                   [--strength S | --max-mrms X] [--patch-size N] [--band F] [--scheme S]
    meshmark verify ORIGINAL SUSPECT --key KEY.json [--threshold 0.8] [--json]
    meshmark attack NAME INPUT OUTPUT [--level X] [--seed N]
    meshmark register | list | remove | identify ...     (the owner registry)
    meshmark bench [--quick]
    meshmark batch embed|scan|verify ...                  (catalogues, on Dask)
    meshmark demo

Each command module has ``register(subparsers)`` (adds its parser, sets ``func``) and
its handlers. Exit codes: 0 success (verify: watermark present), 1 verify: absent, 2 any
error, 3 an internal error (a bug in meshmark: please report it). Every failure is one
line on stderr, never a traceback, and leaves no partial output; 0 and 1 are never a
failure, so a script can read 1 as "absent".
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from meshmark.errors import MeshmarkError
from meshmark.version import __version__

#: The command modules, in the order ``meshmark --help`` lists them.
COMMANDS = ("embed", "verify", "attack", "registry", "bench", "batch", "demo")


#: Exit code of an unexpected exception (a bug): distinct from 0/1 (verdicts) and 2.
EXIT_INTERNAL = 3

EPILOG = ("exit codes: 0 success (verify: watermark present), 1 verify: absent, "
          "2 any error (one line on stderr, no output written), 3 internal error")


class Parser(argparse.ArgumentParser):
    """argparse with the one-line error rule: a usage error is one line, exit 2."""

    def error(self, message: str) -> NoReturn:
        _error(f"{self.prog}: error: {message} (see {self.prog} --help)")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="meshmark",
        description="Robust, invisible ownership watermarks for 3D triangle meshes.",
        epilog=EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"meshmark {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"meshlab_filters.cli.{name}").register(sub)
    return parser


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that Python's own flush at exit cannot fail again
    (a closed pipe or a full device) and print a traceback after our one line."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):  # no real stdout (pytest capture, ...)
        pass


def _error(message: str) -> None:
    """One line on stderr (a broken stderr is ignored: there is nowhere left to say it)."""
    try:
        print(" ".join(str(message).split()), file=sys.stderr)
    except (OSError, ValueError):
        pass


def _os_error(exc: OSError) -> str:
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    where = f" {' -> '.join(names)}" if names else ""
    return f"meshmark: error: cannot access{where}: {exc.strerror or exc}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring)."""
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse: usage error (2), --help/--version (0)
            return exc.code if isinstance(exc.code, int) else 2
        code = int(args.func(args))
        try:
            sys.stdout.flush()  # a write error must surface here, not at interpreter exit
        except BrokenPipeError:
            raise
        except OSError as exc:
            _silence_stdout()
            _error(f"meshmark: error: cannot write the standard output: "
                   f"{exc.strerror or exc}")
            return 2
        return code
    except BrokenPipeError:  # the reader went away (``| head``): nothing left to say
        _silence_stdout()
        return 2
    except MeshmarkError as exc:
        _error(f"meshmark: error: {exc}")
        return 2
    except KeyboardInterrupt:
        _error("meshmark: interrupted")
        return 2
    except OSError as exc:  # permissions, a full disk or /dev/full, a vanished folder
        # files meshmark writes or reads fail as FileError/MeshError with their name; an
        # OSError without a file name comes from printing to the standard output
        if exc.filename is None:
            _silence_stdout()
            _error(f"meshmark: error: cannot write the standard output: "
                   f"{exc.strerror or exc}")
            return 2
        _error(_os_error(exc))
        return 2
    except MemoryError:
        _error("meshmark: internal error: out of memory")
        return EXIT_INTERNAL
    except RecursionError:
        _error("meshmark: internal error: recursion too deep")
        return EXIT_INTERNAL
    except Exception as exc:  # noqa: BLE001 - a bug: still one line, never exit 0/1
        _error(f"meshmark: internal error: {type(exc).__name__}: {exc} "
               "(please report this)")
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
