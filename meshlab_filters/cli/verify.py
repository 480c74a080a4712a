"""``meshmark verify ORIGINAL SUSPECT --key KEY`` (or ``SUSPECT --registry DIR``).

A glTF ORIGINAL (``.gltf``/``.glb``) is checked mesh by mesh with its per-mesh keys
(``meshmark.usecases_gltf.check_gltf``); a glTF SUSPECT of any original is read through
the loader table (whole scene, welded). ``--report`` writes the HTML evidence
(``meshmark.report``); the exit code stays the verdict.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import meshmark
from meshlab_filters.cli.options import Progress, checked, positive
from meshmark import defaults, params
from meshmark.errors import InputError, MeshmarkError
from meshmark.files import FileSet, check_target


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify", help="check a suspect mesh for the key's watermark "
                                      "(exit 0 present, 1 absent, 2 error)")
    p.add_argument("meshes", nargs="+", metavar="MESH",
                   help="ORIGINAL SUSPECT (or only SUSPECT with --registry)")
    p.add_argument("--key", help="secret key file (JSON) of ORIGINAL")
    p.add_argument("--max-false-positive", type=checked(params.check_max_false_positive),
                   metavar="P", default=defaults.DEFAULT_MAX_FALSE_POSITIVE,
                   help="present when the probability that a mesh not carrying this key's "
                        "mark scores as high is at most P (default "
                        f"{defaults.DEFAULT_MAX_FALSE_POSITIVE:g}; in (0, 1))")
    p.add_argument("--threshold", type=checked(params.check_threshold), default=None,
                   help="the paper's protocol instead: present when the bit correlation is "
                        f"at least this, in (0, 1] (the paper uses {defaults.DEFAULT_THRESHOLD})")
    p.add_argument("--jobs", type=positive(int), default=None,
                   help="threads for the original's eigen-solves (default: all cores)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--registry", default=None,
                   help="identify the original in this registry (no ORIGINAL/--key needed)")
    p.add_argument("--report", metavar="HTML", default=None,
                   help="also write a self-contained HTML report (verdict in words, "
                        "pictures, SHA-256 record); for a glTF original with several "
                        "marked meshes, one report per mesh, HTML stem + '.<mesh label>'")
    p.add_argument("--force", action="store_true", help="overwrite an existing --report")
    from meshlab_filters.cli.registry import add_max_candidates_option

    add_max_candidates_option(p)
    p.set_defaults(func=cmd_verify)


def cmd_verify(args: argparse.Namespace) -> int:
    from meshlab_filters.io import load_mesh
    from meshmark import formats

    if args.registry is not None:
        if len(args.meshes) != 1:
            raise MeshmarkError("with --registry give only the SUSPECT mesh")
        if args.report:
            raise InputError("--report needs ORIGINAL SUSPECT --key KEY, not --registry")
        from meshlab_filters.cli.registry import identify_and_verify

        outcome = identify_and_verify(args.meshes[0], args.registry, threshold=args.threshold,
                                      max_false_positive=args.max_false_positive,
                                      max_candidates=args.max_candidates)
        return report_registry_verify(args, outcome)
    if len(args.meshes) != 2 or args.key is None:
        raise MeshmarkError("verify needs ORIGINAL SUSPECT --key KEY (or SUSPECT --registry DIR)")
    if args.report:  # before the work
        from meshmark.report import require

        require("jinja2", "matplotlib")
        check_target(args.report, force=args.force)
    if formats.is_scene(args.meshes[0]):
        return _verify_scene(args)
    key = meshmark.Key.load(args.key)
    original = load_mesh(args.meshes[0])
    suspect = load_mesh(args.meshes[1])
    result = meshmark.verify(original.V, original.F, suspect.V, suspect.F, key,
                             threshold=args.threshold,
                             max_false_positive=args.max_false_positive, jobs=args.jobs,
                             progress=Progress("verifying", enabled=None if not args.json
                                               else False))
    extra = None
    if args.report:
        from meshmark.report import report_from_verify

        info = report_from_verify(
            args.report, V_original=original.V, F_original=original.F, V_suspect=suspect.V,
            F_suspect=suspect.F, key=key, result=result, force=args.force,
            files={"original": args.meshes[0], "suspect": args.meshes[1], "key": args.key})
        extra = {"report": info["path"]}
    return report_verify(args, result, extra=extra)


def _verify_scene(args: argparse.Namespace) -> int:
    """A glTF original: every mesh with a key; present when any of them is."""
    from meshlab_filters.io import load_mesh
    from meshmark import formats
    from meshmark.usecases_gltf import check_gltf

    original, suspect_path = args.meshes
    suspect: Any = suspect_path
    if not formats.is_scene(suspect_path):
        loaded = load_mesh(suspect_path)
        suspect = (loaded.V, loaded.F)
    checks = check_gltf(original, suspect, args.key, threshold=args.threshold,
                        max_false_positive=args.max_false_positive)
    reports: dict[str, str] = {}
    if args.report:
        from meshmark.report import evidence_from_verify, render_report

        base = Path(args.report)
        with FileSet(force=args.force) as files:  # every report or none
            for c in checks:
                path = base if len(checks) == 1 else base.with_name(
                    f"{base.stem}.{c.label}{base.suffix or '.html'}")
                html, _ = render_report(**evidence_from_verify(
                    V_original=c.V_original, F_original=c.F_original,
                    V_suspect=c.V_suspect, F_suspect=c.F_suspect, key=c.key,
                    result=c.result,
                    files={"original": original, "suspect": suspect_path,
                           "key": c.key_path}))
                reports[c.label] = str(files.add_bytes(path, html))
            files.commit()
    docs = {c.label: c.result.to_dict() for c in checks}
    present = any(d["present"] for d in docs.values())
    if args.json:
        print(json.dumps({"present": present, "meshes": docs,
                          **({"reports": reports} if reports else {})}))
    else:
        for label, d in docs.items():
            print(f"mesh {label}: " + verdict_line(d))
        for label, path in reports.items():
            print(f"report ({label}): {path}")
    return 0 if present else 1


def verdict_line(doc: dict[str, Any]) -> str:
    """One line of a ``VerifyResult.to_dict()``."""
    verdict = "PRESENT" if doc["present"] else "absent"
    line = f"watermark {verdict}: "
    if doc.get("decision_rule"):
        line += (f"false-alarm probability {_probability(doc)} "
                 f"(statistic {doc['statistic']:.2f}; rule: {doc['decision_rule']}), ")
    line += (f"correlation {doc['correlation']:.4f}, {doc['bit_errors']}/{doc['bits']} "
             f"bit errors, binomial false-positive probability "
             f"{doc['false_positive_probability']:.3g}")
    if doc.get("message") is not None:
        line += f", message {doc['message']!r}"
    return line


def report_registry_verify(args: argparse.Namespace, outcome: Any) -> int:
    """Print a ``verify --registry`` outcome; exit 0 present, 1 when no registered
    original matches (its own JSON fields ``matched``, ``reason``, ``tried``, ...)."""
    from meshlab_filters.cli.registry import report_registry_text

    if outcome.matched:
        if args.json:
            return report_verify(args, outcome.result, extra=outcome.to_dict())
        code = report_verify(args, outcome.result)
        print("\n".join(report_registry_text(outcome)))
        return code
    if args.json:
        # No verdict was read, so the verdict fields are null rather than made-up zeros.
        print(json.dumps({"present": False, "correlation": None, "threshold": args.threshold,
                          "bits": None, "bit_errors": None,
                          "false_positive_probability": None, "message": None,
                          **outcome.to_dict()}))
    else:
        print("\n".join(report_registry_text(outcome)))
    return 1


def report_verify(args: argparse.Namespace, result: Any, extra: dict | None = None) -> int:
    """Print the verdict (a line, or JSON with ``--json``); exit 0 present, 1 absent."""
    if result is None:
        doc = {"present": False, "correlation": 0.0, "threshold": args.threshold,
               "bits": 0, "bit_errors": 0, "false_positive_probability": 1.0, "message": None,
               "statistic": 0.0, "false_alarm_probability": 1.0, "decision_rule": ""}
    else:
        doc = result.to_dict()
    if extra:
        doc.update(extra)
    if args.json:
        print(json.dumps(doc, allow_nan=False))
    else:
        line = verdict_line(doc)
        if extra and extra.get("original"):
            line += f", original: {extra['original']}"
        print(line)
        if extra and extra.get("report"):
            print(f"report: {extra['report']}")
    return 0 if doc["present"] else 1


def _probability(doc: dict[str, Any]) -> str:
    """The false-alarm probability as text; below float range, from its log10."""
    p = doc["false_alarm_probability"]
    if p > 0 or "log10_false_alarm" not in doc:
        return f"{p:.3g}"
    return f"10^{doc['log10_false_alarm']:.1f}"
