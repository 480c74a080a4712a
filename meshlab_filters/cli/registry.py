"""Registry sub-commands of the ``meshmark`` command line (issue 6, paper §3.2).

    meshmark register ORIGINAL --key KEY [--registry DIR] [--json]
    meshmark list [--registry DIR] [--json]
    meshmark remove ID [--registry DIR]
    meshmark identify SUSPECT [--registry DIR] [--top N] [--no-rerank] [--json]

``register`` creates the registry if needed; ``list``, ``remove``, ``identify`` and
``verify --registry`` refuse a folder without one ("no registry at PATH") and create
nothing. ``--registry`` defaults to ``$MESHMARK_REGISTRY`` or the per-user data folder
(:func:`meshmark.registry.default_registry_dir`). The main command line also calls
:func:`identify_and_verify` (``verify SUSPECT --registry DIR``) and
:func:`register_after_embed` (``embed --register``).

Identification itself (descriptor ranking, re-ranking by registration, verifying the
candidates) is :mod:`meshmark.registry.identify`; this module reads the files.

Entries and attempts are handed out as JSON-safe dicts so that callers can print them
with ``json.dumps`` unchanged.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

import meshmark
from meshmark import defaults
from meshmark.bases_cache import original_bases, write_bases
from meshmark.errors import KeyMismatchError, MeshmarkError
from meshmark.registry import DB_NAME, Match, Registration, Registry, default_registry_dir
from meshmark.registry.database import inspect_database
from meshmark.registry.descriptors import DESCRIPTOR_VERSION, augmented_descriptors
from meshmark.registry.identify import (
    MAX_CANDIDATES,
    Outcome,
    identify_mesh,
    json_float,
    verify_candidates,
)
from meshmark.watermark import check_original


def _load(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(V (m,3) float64, F (t,3) int64) of a mesh file, through ``meshlab_filters.io``."""
    from meshlab_filters.io import load_mesh

    mesh = load_mesh(Path(path))
    return np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)


def register_original(original_path: str | os.PathLike, key_path: str | os.PathLike,
                      registry_dir: str | os.PathLike | None = None, *,
                      cache_bases: bool = True) -> Registration:
    """Register ORIGINAL with its key file; returns what was done (new or existing entry).

    cache_bases: also solve and store the original's band bases for this key
    (:mod:`meshmark.bases_cache`, about 400 bytes per vertex at the defaults), so that
    ``verify --registry`` skips the original's eigen-solves; kept when already stored.

    The key must parse as a ``meshmark.Key`` (else :class:`~meshmark.errors.KeyFormatError`)
    and its fingerprint must be ORIGINAL's geometry — the check ``verify`` makes,
    :func:`meshmark.watermark.check_original` (else
    :class:`~meshmark.errors.KeyMismatchError`). The canonical key text is stored.
    """
    root = Path(registry_dir).expanduser() if registry_dir is not None else None
    # Another program's database is refused before the slow part (reading, describing).
    inspect_database((root or default_registry_dir()) / DB_NAME)
    key = meshmark.Key.load(key_path)
    V, F = _load(original_path)
    try:
        check_original(V, F, key)
    except KeyMismatchError as exc:
        raise KeyMismatchError(f"key {key_path} does not fit {original_path}: {exc}") from exc
    try:
        desc = augmented_descriptors(V, F)
    except MeshmarkError as exc:
        raise MeshmarkError(f"cannot describe {original_path}: {exc}") from exc
    with Registry(root, mode="create") as reg:
        done = reg.register(original_path, key.to_json(), desc,
                            descriptor_version=DESCRIPTOR_VERSION, n_vertices=len(V),
                            n_faces=len(F))
        path, key_sha = reg.bases_path(done.entry.id)
        if cache_bases and not path.is_file():
            bases = original_bases(V, F, key)
            reg.store_bases(done.entry.id,
                            lambda tmp: write_bases(tmp, bases, key_digest=key_sha))
        return done


def registration_dict(done: Registration) -> dict[str, Any]:
    """The entry as a JSON-safe dict, with ``existing`` and ``same_original`` (ids)."""
    return {**done.entry.to_dict(), "existing": done.existing,
            "same_original": list(done.same_original)}


def register_after_embed(original_path: str | os.PathLike, key_path: str | os.PathLike,
                         registry_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """What ``meshmark embed --register`` calls: register and return :func:`registration_dict`."""
    return registration_dict(register_original(original_path, key_path, registry_dir))


def identify(suspect_path: str | os.PathLike, registry_dir: str | os.PathLike | None = None,
             *, top: int = 5, rerank_candidates: bool = True) -> list[Match]:
    """The ``top`` registered originals closest to the suspect file, closest first
    (see :func:`identify_mesh`). Reads the registry only."""
    with Registry(registry_dir, mode="read") as reg:  # before the (slow) mesh read
        V, F = _load(suspect_path)
        return identify_mesh(V, F, reg, top=top, rerank_candidates=rerank_candidates,
                             load=_load)


def identify_and_verify(suspect_path: str | os.PathLike,
                        registry_dir: str | os.PathLike | None = None, *,
                        threshold: float | None = None,
                        max_false_positive: float = defaults.DEFAULT_MAX_FALSE_POSITIVE,
                        max_candidates: int = MAX_CANDIDATES) -> Outcome:
    """Identify the suspect's original, then verify the candidates in order
    (:func:`meshmark.registry.identify.verify_candidates`); reads the registry only.

    Returns the :class:`~meshmark.registry.identify.Outcome`: ``match``/``result`` (the
    entry whose watermark reads present and its ``VerifyResult``, or ``None``),
    ``attempts``, ``candidates``, ``untried``, ``reason``; ``to_dict()`` is its JSON.
    """

    def verify(V_o, F_o, V, F, key, bases=None):
        return meshmark.verify(V_o, F_o, V, F, key, threshold=threshold,
                               max_false_positive=max_false_positive, bases=bases)

    with Registry(registry_dir, mode="read") as reg:
        V_s, F_s = _load(suspect_path)
        return verify_candidates(V_s, F_s, reg, load=_load, verify=verify,
                                 max_candidates=max_candidates)


# -- command line -------------------------------------------------------------------------
def _add_registry_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--registry", default=None, metavar="DIR",
                   help="registry folder (default: $MESHMARK_REGISTRY or "
                        "~/.local/share/meshmark/registry)")


def cmd_register(args: argparse.Namespace) -> int:
    done = register_original(args.original, args.key, args.registry,
                             cache_bases=not args.no_bases_cache)
    entry = done.entry
    if args.json:
        print(json.dumps(registration_dict(done)))
        return 0
    if done.existing:
        print(f"{args.original} is already registered with this key as id {entry.id} "
              f"({entry.name}); nothing added")
    else:
        print(f"registered {args.original} as id {entry.id} ({entry.n_vertices} vertices, "
              f"sha256 {entry.sha256[:12]})")
    if done.same_original:
        ids = ", ".join(str(i) for i in done.same_original)
        print(f"note: the same original is also registered with other keys as id {ids} "
              "(per-customer copies)")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    with Registry(args.registry, mode="read") as reg:
        entries = reg.list()
    if args.json:
        print(json.dumps([e.to_dict() for e in entries]))
        return 0
    if not entries:
        print("registry is empty")
        return 0
    print(f"{'id':>5}  {'vertices':>9}  {'faces':>9}  {'sha256':12}  {'created':24}  name")
    for e in entries:
        print(f"{e.id:>5}  {e.n_vertices:>9}  {e.n_faces:>9}  {e.sha256[:12]:12}  "
              f"{e.created:24}  {e.name}")
    return 0


def cmd_remove(args: argparse.Namespace) -> int:
    with Registry(args.registry, mode="write") as reg:
        entry = reg.remove(args.id)
    if entry is None:
        print(f"removed damaged entry id {args.id} (its stored file, if any, was left in "
              "objects/)")
    else:
        print(f"removed id {entry.id} ({entry.name})")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    matches = identify(args.suspect, args.registry, top=args.top,
                       rerank_candidates=not args.no_rerank)
    if args.json:
        print(json.dumps([{"rank": i + 1, "distance": json_float(m.distance),
                           "residual": json_float(m.residual), **m.entry.to_dict()}
                          for i, m in enumerate(matches)]))
        return 0
    if not matches:
        print("registry is empty")
        return 1
    print(f"{'rank':>4}  {'id':>5}  {'distance':>9}  {'residual':>9}  name")
    for i, m in enumerate(matches):
        res = "-" if m.residual is None else f"{m.residual:9.5f}"
        print(f"{i + 1:>4}  {m.entry.id:>5}  {m.distance:9.5f}  {res:>9}  {m.entry.name}")
    return 0


def _count(value: str) -> int:
    """An option's count: an integer >= 1."""
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def _entry_id(value: str) -> int:
    """An entry id: any integer (ids out of SQLite's range match no entry)."""
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an entry id, got {value!r}") from None


def add_max_candidates_option(p: argparse.ArgumentParser) -> None:
    """``--max-candidates N`` (for ``verify --registry``)."""
    p.add_argument("--max-candidates", type=_count, default=MAX_CANDIDATES, metavar="N",
                   help="with --registry: verify at most N candidates (default "
                        f"{MAX_CANDIDATES}; those left untried are reported)")


def report_registry_text(outcome: Outcome) -> list[str]:
    """Text lines for a ``verify --registry`` outcome, after the verdict line if any."""
    if outcome.matched:
        e = outcome.match.entry  # type: ignore[union-attr]
        return [f"original: id {e.id} ({e.name}), candidate {len(outcome.attempts)} of "
                f"{outcome.candidates} tried"]
    lines = [f"no registered original matches: {outcome.reason}"]
    for a in outcome.attempts:
        e = a.match.entry
        what = (f"error: {a.error}" if a.result is None else
                f"{'PRESENT' if a.result.present else 'absent'}, correlation "
                f"{a.result.correlation:.4f}")
        lines.append(f"  tried id {e.id} ({e.name}), distance {a.match.distance:.5f}: {what}")
    if outcome.untried:
        lines.append(f"  {outcome.untried} more candidate(s) not tried: raise "
                     f"--max-candidates (now {outcome.max_candidates}) to try them")
    return lines


def register(subparsers: Any) -> None:
    """Add ``register``, ``list``, ``remove`` and ``identify`` to the ``meshmark`` parser."""
    p = subparsers.add_parser("register", help="add an original and its key to the registry")
    p.add_argument("original", help="the original (unwatermarked) mesh")
    p.add_argument("--key", required=True, help="its secret key file (JSON)")
    p.add_argument("--json", action="store_true", help="print the entry as JSON")
    p.add_argument("--no-bases-cache", action="store_true",
                   help="do not store the original's band bases (about 400 bytes per vertex "
                        "at the defaults); verify --registry then solves them every time")
    _add_registry_option(p)
    p.set_defaults(func=cmd_register)

    p = subparsers.add_parser("list", help="list the registered originals")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    _add_registry_option(p)
    p.set_defaults(func=cmd_list)

    p = subparsers.add_parser("remove", help="remove a registered original by id")
    p.add_argument("id", type=_entry_id, help="entry id (see 'meshmark list')")
    _add_registry_option(p)
    p.set_defaults(func=cmd_remove)

    p = subparsers.add_parser("identify", help="find which registered original a suspect "
                                               "mesh comes from")
    p.add_argument("suspect", help="the suspect mesh")
    p.add_argument("--top", type=_count, default=5, help="how many candidates to show (default 5)")
    p.add_argument("--no-rerank", action="store_true",
                   help="rank by the shape descriptor only (skip the registration of the "
                        "nearest candidates)")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    _add_registry_option(p)
    p.set_defaults(func=cmd_identify)
