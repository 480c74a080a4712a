"""``meshmark batch embed|scan|verify`` (issue 14, SPEC §5): many meshes at once, on Dask.

    meshmark batch embed SOURCES... --out DIR [--register [--registry DIR]]
                   [--bits K | --message TEXT] [--strength S] [--patch-size N] [--band F]
                   [--scheme S] [--adaptive] [--tangent T] [--seed N] [--force] [DASK]
                   [--json] [--quiet]
    meshmark batch scan SUSPECTS... [--registry DIR] [--report PATH] [--max-candidates N]
                   [--max-false-positive P | --threshold T] [DASK] [--json] [--quiet]
    meshmark batch verify MANIFEST [--report PATH] [--max-false-positive P | --threshold T]
                   [DASK] [--json] [--quiet]

    DASK: --jobs N (local worker processes, default: the number of cores)
          | --scheduler tcp://HOST:PORT (an existing cluster)

SOURCES/SUSPECTS are mesh files, folders (searched recursively for .obj .off .ply .stl) or
manifests (.csv with a ``path`` column, or a .json list); the verify MANIFEST has the
columns ``original``, ``suspect``, ``key``. ``batch embed`` writes ``DIR/<name>`` and
``DIR/<name stem>.key.json`` per item, ``DIR/report.csv`` and ``DIR/report.jsonl``, and a
journal that makes a rerun finish an interrupted batch (see :mod:`meshlab_filters.batch`).
``batch scan`` verifies each suspect as ``verify SUSPECT --registry`` does. Verdicts are
``meshmark verify``'s: calibrated (false-alarm probability at most P) unless ``--threshold``
selects the paper's rule. With ``--json`` one JSON object per item is printed on stdout as
it completes.

Exit codes: 0 when every item was processed (whatever the verdicts), 2 when any item
failed or the batch could not start (one line on stderr), 3 for an internal error.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from meshlab_filters.cli.options import parse_seed, positive
from meshmark import defaults
from meshmark.errors import MeshmarkError
from meshmark.registry.identify import MAX_CANDIDATES


def _jobs(value: str) -> int:
    """argparse type of --jobs: an integer in [1, 1024]."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None
    if not 1 <= n <= 1024:
        raise argparse.ArgumentTypeError("--jobs must be in [1, 1024]")
    return n


def _band(value: str) -> float:
    """argparse type of --band: a fraction in (0, 1]."""
    x = positive(float)(value)
    if x > 1:
        raise argparse.ArgumentTypeError(f"--band must be a fraction in (0, 1], got {value!r}")
    return x


def _scheduler(value: str) -> str:
    if "://" not in value or value.split("://", 1)[1] in ("", ":"):
        raise argparse.ArgumentTypeError(f"expected an address like tcp://HOST:PORT, got "
                                         f"{value!r}")
    return value


def _common(p: argparse.ArgumentParser) -> None:
    dask = p.add_mutually_exclusive_group()
    dask.add_argument("--jobs", type=_jobs, default=None, metavar="N",
                      help=f"local worker processes (default: the number of cores, "
                           f"{os.cpu_count() or 1} here)")
    dask.add_argument("--scheduler", type=_scheduler, default=None, metavar="ADDRESS",
                      help="run on an existing Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object per item on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def _add_verdict(p: argparse.ArgumentParser) -> None:
    """The verdict options of ``meshmark verify``, and ``--report``."""
    rule = p.add_mutually_exclusive_group()
    rule.add_argument("--max-false-positive", type=float, metavar="P",
                      default=defaults.DEFAULT_MAX_FALSE_POSITIVE,
                      help="present when the probability that a mesh not carrying the key's "
                           "mark scores as high is at most P (default "
                           f"{defaults.DEFAULT_MAX_FALSE_POSITIVE:g}; in (0, 1))")
    rule.add_argument("--threshold", type=float, default=None,
                      help="the paper's protocol instead: present when the bit correlation "
                           f"is at least this (the paper uses {defaults.DEFAULT_THRESHOLD})")
    p.add_argument("--report", default=None, metavar="PATH",
                   help="write PATH.csv and PATH.jsonl (or report.csv/.jsonl in PATH if it "
                        "is a folder or ends with '/')")


def register(subparsers: Any) -> None:
    """Add ``batch embed|scan|verify`` to the ``meshmark`` parser."""
    p = subparsers.add_parser("batch", help="embed, scan or verify many meshes at once "
                                            "(Dask: local processes or a cluster)",
                              description=__doc__.split("\n\n")[1] if __doc__ else None,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="batch_command", metavar="ACTION")
    sub.required = True

    e = sub.add_parser("embed", help="watermark every mesh of SOURCES into DIR, one key each")
    e.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="mesh file, folder (recursive) or manifest (.csv/.json)")
    e.add_argument("--out", required=True, metavar="DIR",
                   help="output folder: marked meshes, keys, report, journal")
    e.add_argument("--seed", type=parse_seed, default=None,
                   help="one secret seed for every item (default: a fresh random one per "
                        "item, stored in its key)")
    payload = e.add_mutually_exclusive_group()
    payload.add_argument("--bits", type=positive(int), default=defaults.DEFAULT_BITS,
                         help=f"watermark length k (default {defaults.DEFAULT_BITS})")
    payload.add_argument("--message", help="text payload (owner id, …), error-protected")
    e.add_argument("--strength", type=positive(float), default=defaults.DEFAULT_STRENGTH,
                   help="strength as a fraction of the bounding-box diagonal "
                        f"(default {defaults.DEFAULT_STRENGTH})")
    e.add_argument("--patch-size", type=positive(int), default=defaults.DEFAULT_PATCH_SIZE,
                   help=f"vertices per sub-mesh (default {defaults.DEFAULT_PATCH_SIZE})")
    e.add_argument("--band", type=_band, default=defaults.DEFAULT_BAND,
                   help=f"low-frequency fraction carrying the mark "
                        f"(default {defaults.DEFAULT_BAND})")
    e.add_argument("--scheme", choices=defaults.SCHEME_NAMES,
                   default=defaults.DEFAULT_SCHEME, help="watermarking scheme")
    e.add_argument("--adaptive", action="store_true",
                   help="adaptive strength per sub-mesh (paper §4.2)")
    e.add_argument("--tangent", type=positive(float, zero=True), default=None,
                   help="meshmark scheme: relative RMS of the tangential displacement")
    e.add_argument("--register", action="store_true",
                   help="also store every original and its key in the owner registry")
    e.add_argument("--registry", default=None, metavar="DIR",
                   help="registry folder for --register (default: the per-user registry)")
    e.add_argument("--force", action="store_true",
                   help="embed every item again and overwrite files in DIR that this "
                        "batch did not write")
    _common(e)
    e.set_defaults(func=handler)

    s = sub.add_parser("scan", help="identify and verify every suspect against the registry")
    s.add_argument("sources", nargs="+", metavar="SUSPECT",
                   help="mesh file, folder (recursive) or manifest (.csv/.json)")
    s.add_argument("--registry", default=None, metavar="DIR",
                   help="registry folder (default: $MESHMARK_REGISTRY or the per-user one)")
    s.add_argument("--max-candidates", type=positive(int), default=MAX_CANDIDATES,
                   metavar="N",
                   help="verify at most N candidates per suspect, as verify --registry "
                        f"(default {MAX_CANDIDATES}; those left untried are counted)")
    _add_verdict(s)
    _common(s)
    s.set_defaults(func=handler)

    v = sub.add_parser("verify", help="verify the (original, suspect, key) rows of a manifest")
    v.add_argument("manifest", metavar="MANIFEST",
                   help=".csv (header original,suspect,key) or .json list of such objects")
    _add_verdict(v)
    _common(v)
    v.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    """Run ``meshmark batch ...``; returns the exit code.

    A bad item is a failed row, never an exception; what a user can cause before the
    batch starts raises ``MeshmarkError`` (one line, exit 2). Anything else is a bug and
    is left to :func:`meshlab_filters.cli.main` (one line ``internal error``, exit 3).
    """
    return _run(args)


def _run(args: argparse.Namespace) -> int:
    from meshlab_filters import batch

    if args.batch_command == "embed":
        out = Path(args.out).expanduser()
        if out.exists() and not out.is_dir():
            raise MeshmarkError(f"--out {out} exists and is not a folder")
        if not out.parent.is_dir():
            raise MeshmarkError(f"cannot create {out}: folder {out.parent} does not exist")
        items = batch.discover(args.sources, exclude=out)
        options = batch.EmbedOptions(bits=args.bits, message=args.message,
                                     strength=args.strength, patch_size=args.patch_size,
                                     band=args.band, scheme=args.scheme,
                                     adaptive=args.adaptive or None, tangent=args.tangent,
                                     seed=args.seed)
        job = batch.EmbedBatch(items, out, options, register=args.register,
                               registry=args.registry, force=args.force,
                               json_lines=args.json, quiet=args.quiet)
        plan = job.plan()  # refuse collisions and foreign files before a cluster starts
        with batch.dask_client(args.jobs, args.scheduler) as client:
            code = job.run(client, plan)
        _summary(args, job.counts, f"; report: {out / 'report.csv'}")
        return code

    from meshmark.verification import check_max_false_positive

    check_max_false_positive(args.max_false_positive)  # before a cluster starts
    prefix = batch.report_prefix(args.report, None)
    if prefix is not None:
        batch.Report.check(prefix)  # before a cluster starts
    job = batch.ReadBatch(prefix, max_false_positive=args.max_false_positive,
                          threshold=args.threshold, json_lines=args.json, quiet=args.quiet)
    if args.batch_command == "scan":
        suspects = batch.discover(args.sources)
        from meshmark.registry import Registry, RegistryError

        # read-only: a missing or empty registry fails before Dask starts, creating nothing
        with Registry(args.registry, mode="read") as reg:
            if len(reg) == 0:
                raise RegistryError(f"registry {reg.root} has no entries")
        with batch.dask_client(args.jobs, args.scheduler) as client:
            code = job.scan(client, suspects, args.registry,
                            max_candidates=args.max_candidates)
    else:
        manifest = Path(args.manifest)
        if not manifest.is_file():
            raise MeshmarkError(f"cannot read manifest {manifest}: no such file")
        rows = batch.read_verify_manifest(manifest)
        with batch.dask_client(args.jobs, args.scheduler) as client:
            code = job.verify(client, manifest, rows)
    extra = f"; report: {prefix}.csv" if prefix is not None else ""
    _summary(args, job.counts, extra)
    return code


def _summary(args: argparse.Namespace, counts: dict[str, int], extra: str) -> None:
    if args.quiet:
        return
    print(f"batch {args.batch_command}: {counts['ok']} ok, {counts['failed']} failed, "
          f"{counts['skipped']} skipped{extra}", file=sys.stderr)
