"""``meshmark verify ORIGINAL SUSPECT --key KEY`` (or ``SUSPECT --registry DIR``)."""

from __future__ import annotations

import argparse
import json
from typing import Any

import meshmark
from meshlab_filters.cli.options import Progress
from meshmark import defaults
from meshmark.errors import MeshmarkError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify", help="check a suspect mesh for the key's watermark "
                                      "(exit 0 present, 1 absent, 2 error)")
    p.add_argument("meshes", nargs="+", metavar="MESH",
                   help="ORIGINAL SUSPECT (or only SUSPECT with --registry)")
    p.add_argument("--key", help="secret key file (JSON) of ORIGINAL")
    p.add_argument("--threshold", type=float, default=defaults.DEFAULT_THRESHOLD,
                   help="correlation threshold for 'present' "
                        f"(default {defaults.DEFAULT_THRESHOLD})")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--registry", default=None,
                   help="identify the original in this registry (no ORIGINAL/--key needed)")
    p.set_defaults(func=cmd_verify)


def cmd_verify(args: argparse.Namespace) -> int:
    from meshlab_filters.io import load_mesh

    if args.registry is not None:
        if len(args.meshes) != 1:
            raise MeshmarkError("with --registry give only the SUSPECT mesh")
        from meshlab_filters.cli.registry import identify_and_verify

        entry, result, tried = identify_and_verify(args.meshes[0], args.registry,
                                                   threshold=args.threshold)
        return report_verify(args, result, extra={"original": entry, "tried": tried})
    if len(args.meshes) != 2 or args.key is None:
        raise MeshmarkError("verify needs ORIGINAL SUSPECT --key KEY (or SUSPECT --registry DIR)")
    key = meshmark.Key.load(args.key)
    original = load_mesh(args.meshes[0])
    suspect = load_mesh(args.meshes[1])
    result = meshmark.verify(original.V, original.F, suspect.V, suspect.F, key,
                             threshold=args.threshold,
                             progress=Progress("verifying", enabled=None if not args.json
                                               else False))
    return report_verify(args, result)


def report_verify(args: argparse.Namespace, result: Any, extra: dict | None = None) -> int:
    """Print the verdict (a line, or JSON with ``--json``); exit 0 present, 1 absent."""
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
