"""Registry sub-commands of the ``meshmark`` command line (issue 6, paper §3.2).

    meshmark register ORIGINAL --key KEY [--registry DIR] [--json]
    meshmark list [--registry DIR] [--json]
    meshmark remove ID [--registry DIR]
    meshmark identify SUSPECT [--registry DIR] [--top N] [--no-rerank] [--json]

``--registry`` defaults to ``$MESHMARK_REGISTRY`` or the per-user data folder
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
from meshmark.errors import KeyFormatError, KeyMismatchError, MeshmarkError
from meshmark.registry import Entry, Match, Registry
from meshmark.registry.descriptors import DESCRIPTOR_VERSION, augmented_descriptors
from meshmark.registry.identify import (
    identify_mesh,
    json_float,
    verify_candidates,
)


def _load(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(V (m,3) float64, F (t,3) int64) of a mesh file, through ``meshlab_filters.io``."""
    from meshlab_filters.io import load_mesh

    mesh = load_mesh(Path(path))
    return np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)


def register_original(original_path: str | os.PathLike, key_path: str | os.PathLike,
                      registry_dir: str | os.PathLike | None = None) -> Entry:
    """Register ORIGINAL with its key file; returns the (new or existing) entry.

    The key must parse as a ``meshmark.Key`` and belong to the original (same vertex
    count), otherwise :class:`~meshmark.errors.KeyFormatError` /
    :class:`~meshmark.errors.KeyMismatchError`.
    """
    try:
        key_text = Path(key_path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFormatError(f"cannot read key {key_path}: {exc}") from exc
    key = meshmark.Key.from_json(key_text)
    V, F = _load(original_path)
    if key.n_vertices != len(V):
        raise KeyMismatchError(f"key {key_path} is for a mesh of {key.n_vertices} vertices, "
                               f"{original_path} has {len(V)}")
    try:
        desc = augmented_descriptors(V, F)
    except MeshmarkError as exc:
        raise MeshmarkError(f"cannot describe {original_path}: {exc}") from exc
    with Registry(registry_dir) as reg:
        return reg.add(original_path, key_text, desc, descriptor_version=DESCRIPTOR_VERSION,
                       n_vertices=len(V), n_faces=len(F))


def register_after_embed(original_path: str | os.PathLike, key_path: str | os.PathLike,
                         registry_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """What ``meshmark embed --register`` calls: register and return the entry as a dict."""
    return register_original(original_path, key_path, registry_dir).to_dict()


def identify(suspect_path: str | os.PathLike, registry_dir: str | os.PathLike | None = None,
             *, top: int = 5, rerank_candidates: bool = True) -> list[Match]:
    """The ``top`` registered originals closest to the suspect file, closest first
    (see :func:`identify_mesh`)."""
    V, F = _load(suspect_path)
    with Registry(registry_dir) as reg:
        return identify_mesh(V, F, reg, top=top, rerank_candidates=rerank_candidates,
                             load=_load)


def identify_and_verify(suspect_path: str | os.PathLike,
                        registry_dir: str | os.PathLike | None = None, *,
                        threshold: float = 0.8, top: int = 5
                        ) -> tuple[dict[str, Any] | None, Any, list[dict[str, Any]]]:
    """Identify the suspect's original, then verify the candidates in order
    (:func:`meshmark.registry.identify.verify_candidates`).

    Returns ``(entry, result, tried)``: the matching entry as a dict (``None`` if no
    candidate reads present), its ``VerifyResult`` (``None`` if none was present), and
    the attempts as dicts (``id``, ``name``, ``distance``, ``residual``, and
    ``present``/``correlation`` or ``error``).
    """
    V_s, F_s = _load(suspect_path)

    def verify(V_o, F_o, V, F, key):
        return meshmark.verify(V_o, F_o, V, F, key, threshold=threshold)

    with Registry(registry_dir) as reg:
        match, result, attempts = verify_candidates(V_s, F_s, reg, load=_load, verify=verify,
                                                    top=top)
    tried = [a.to_dict() for a in attempts]
    return (match.entry.to_dict() if match else None), result, tried


# -- command line -------------------------------------------------------------------------
def _add_registry_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--registry", default=None, metavar="DIR",
                   help="registry folder (default: $MESHMARK_REGISTRY or "
                        "~/.local/share/meshmark/registry)")


def cmd_register(args: argparse.Namespace) -> int:
    entry = register_original(args.original, args.key, args.registry)
    if args.json:
        print(json.dumps(entry.to_dict()))
    else:
        print(f"registered {args.original} as id {entry.id} ({entry.n_vertices} vertices, "
              f"sha256 {entry.sha256[:12]})")
    return 0


def cmd_list(args: argparse.Namespace) -> int:
    with Registry(args.registry) as reg:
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
    with Registry(args.registry) as reg:
        entry = reg.remove(args.id)
    print(f"removed id {entry.id} ({entry.name})")
    return 0


def cmd_identify(args: argparse.Namespace) -> int:
    matches = identify(args.suspect, args.registry, top=args.top,
                       rerank_candidates=not args.no_rerank)
    if args.json:
        print(json.dumps([{"rank": i + 1, "distance": m.distance,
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


def _top(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError("--top must be at least 1")
    return n


def register(subparsers: Any) -> None:
    """Add ``register``, ``list``, ``remove`` and ``identify`` to the ``meshmark`` parser."""
    p = subparsers.add_parser("register", help="add an original and its key to the registry")
    p.add_argument("original", help="the original (unwatermarked) mesh")
    p.add_argument("--key", required=True, help="its secret key file (JSON)")
    p.add_argument("--json", action="store_true", help="print the entry as JSON")
    _add_registry_option(p)
    p.set_defaults(func=cmd_register)

    p = subparsers.add_parser("list", help="list the registered originals")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    _add_registry_option(p)
    p.set_defaults(func=cmd_list)

    p = subparsers.add_parser("remove", help="remove a registered original by id")
    p.add_argument("id", type=int, help="entry id (see 'meshmark list')")
    _add_registry_option(p)
    p.set_defaults(func=cmd_remove)

    p = subparsers.add_parser("identify", help="find which registered original a suspect "
                                               "mesh comes from")
    p.add_argument("suspect", help="the suspect mesh")
    p.add_argument("--top", type=_top, default=5, help="how many candidates to show (default 5)")
    p.add_argument("--no-rerank", action="store_true",
                   help="rank by the shape descriptor only (skip the registration of the "
                        "nearest candidates)")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    _add_registry_option(p)
    p.set_defaults(func=cmd_identify)
