"""The HTML verification report: ONE self-contained file a non-expert can read.

``write_report`` renders the Jinja2 template ``templates/report.html.j2`` (autoescaping
on — the decoded message and file names come from untrusted files and must never become
markup) with the figures as base64 PNG data URIs, the style and a tiny self-check script
inline, and a Content-Security-Policy that forbids loading anything else. The file is
written through ``meshmark.files`` (complete under a temporary name, then renamed), so
a report is never half-written. jinja2 is imported inside the functions.
"""

from __future__ import annotations

import base64
import datetime as _dt
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MeshmarkError
from ..files import atomic_write, check_target
from ..mesh import validate_mesh
from ..version import __version__
from .distortion import vertex_displacement
from .evidence import explain, file_sha256, fmt, key_parameters, soft_readings
from .figures import bits_figure, heat_figure, null_figure, png, views_figure

__all__ = ["evidence_from_verify", "render_report", "report_from_verify", "write_report"]

_TEMPLATE = "report.html.j2"

def render_report(*, result: dict[str, Any],
                 V_original: np.ndarray, F_original: np.ndarray,
                 V_suspect_registered: np.ndarray | None = None,
                 F_suspect: np.ndarray | None = None,
                 displacement: np.ndarray | None = None,
                 responses: np.ndarray | None = None,
                 soft_bits: np.ndarray | None = None,
                 watermark: np.ndarray | None = None,
                 hashes: dict[str, str] | None = None,
                 key_digest: str | None = None,
                 parameters: dict[str, Any] | None = None,
                 registration: dict[str, Any] | None = None,
                 files: dict[str, str] | None = None,
                 software: str | None = None,
                 date: str | None = None) -> tuple[str, int]:
    """The self-contained HTML verification report, as text.

    Args:
        result: ``VerifyResult.to_dict()`` (fields added later, like ``statistic`` and
            ``false_alarm_probability``, are shown when present).
        V_original, F_original: (m, 3), (t, 3) the original.
        V_suspect_registered, F_suspect: the suspect in the original's frame (e.g.
            ``soft_readings(...)["V_registered"]`` with F_original); omitted → no views.
        displacement: (m,) |V_w − V| in mesh units when the marked mesh is known (heat
            map); omitted → no heat map.
        responses: (r,) correlations with random keys (``VerifyResult.responses``).
        soft_bits: (k,) soft readings (``soft_readings``); else the hard bits are drawn.
        watermark: (k,) ±1 key bits (``key.watermark``), to show which bits agree.
        hashes: {"original"/"suspect"/"key": hex SHA-256}; key_digest: the key's digest.
        parameters: scheme parameters (never put the secret seed here).
        registration: pose record (``soft_readings(...)["registration"]``).
        files: {"original"/"suspect"/"key": file name shown}.
        software, date: default this meshmark's version and now (UTC).

    Returns ``(html, number of images)``; ``write_report`` writes it.
    """
    try:
        import jinja2
    except ImportError:  # the report extra is optional: say how to get it, in one line
        raise MeshmarkError("the HTML report needs jinja2: pip install 'meshmark[report]'"
                            ) from None

    V0, F0 = validate_mesh(V_original, F_original)
    figures: list[dict[str, str]] = []

    def add(fig, title: str, caption: str) -> None:
        figures.append({"title": title, "caption": caption,
                        "src": "data:image/png;base64," + base64.b64encode(png(fig))
                        .decode("ascii")})

    if V_suspect_registered is not None:
        Vs, Fs = validate_mesh(V_suspect_registered,
                               F_original if F_suspect is None else F_suspect)
        add(views_figure(V0, F0, Vs, Fs), "Original and suspect",
            "Both meshes seen from the same direction (along the original's thinnest axis) "
            "after the suspect was moved, turned and scaled onto the original. If they "
            "overlap, the comparison below compares like with like.")
    if displacement is not None:
        d = np.asarray(displacement, dtype=np.float64)
        if d.shape != (len(V0),):
            raise MeshmarkError(f"displacement must have one value per original vertex "
                                f"({len(V0)}), got {d.shape}")
        add(heat_figure(V0, F0, d, "Watermark displacement on the original"),
            "Where the watermark sits",
            "Where the watermark moved the original's surface, and by how much (bright = "
            "more), in percent of the model's bounding-box diagonal. Front and back views.")
    hard = np.array([1 if c == "1" else -1 for c in str(result.get("extracted", ""))])
    if responses is not None and len(responses):
        add(null_figure(np.asarray(responses), float(result.get("correlation", 0.0)),
                         result.get("threshold"), int(result.get("bits", len(hard)))),
            "The reading against chance",
            "Grey: how well the bits read from the suspect match the watermarks of "
            f"{len(responses)} random keys that were never used — what chance gives. Red: "
            "the match with this key. A red line far to the right of every grey bar means "
            "the match is not a coincidence.")
    if len(hard):
        wm = None if watermark is None else np.where(np.asarray(watermark) > 0, 1, -1)
        soft = None if soft_bits is None else np.asarray(soft_bits, dtype=np.float64)
        add(bits_figure(soft, hard, wm), "Bit by bit",
            "Each bar is one bit of the watermark as read from the suspect. "
            + ("Green bars above zero agree with the key; their height says how clearly."
               if wm is not None else ""))
    words = explain(result)
    record: list[tuple[str, str]] = []
    names = files or {}
    for what in ("original", "suspect", "key"):
        if hashes and what in hashes:
            label = f"SHA-256 of the {what}" + (f" ({names[what]})" if what in names else "")
            record.append((label, hashes[what]))
    if key_digest:
        record.append(("key digest (SHA-256 of its contents)", key_digest))
    for k_, v in (parameters or {}).items():
        record.append((f"parameter: {k_}", fmt(v)))
    reg = registration if registration is not None else result.get("registration") or {}
    for k_, v in reg.items():
        record.append((f"registration: {k_}", fmt(v)))
    for k_ in ("scheme", "bits", "bit_errors", "correlation", "threshold",
               "false_positive_probability", "statistic", "false_alarm_probability",
               "decision_rule", "message_crc_ok", "missing_fraction", "response_count",
               "response_max"):
        if k_ in result:
            record.append((k_.replace("_", " "), fmt(result[k_])))
    record.append(("software", software or f"meshmark {__version__}"))
    record.append(("date", date or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")))
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(Path(__file__).parent / "templates")),
        autoescape=True, undefined=jinja2.StrictUndefined)
    html = env.get_template(_TEMPLATE).render(
        present=bool(result.get("present")), verdict=words["verdict"],
        probability_words=words["probability"], message=result.get("message"),
        missing=float(result.get("missing_fraction", 0.0)), figures=figures, record=record,
        title=f"meshmark verification — {names.get('suspect', 'suspect')}")
    return html, len(figures)


def write_report(path: str | os.PathLike, *, force: bool = False,
                 **fields: Any) -> dict[str, Any]:
    """Write the report of ``render_report(**fields)`` to ``path``.

    The target is checked before any figure is drawn (``meshmark.files.check_target``:
    an existing file needs ``force``) and the file is written complete under a temporary
    name, then renamed: a reader never sees half a report, a failure leaves none.

    Returns {"path", "bytes", "images", "seconds"}.
    """
    t0 = time.perf_counter()
    check_target(path, force=force)
    html, images = render_report(**fields)
    out = atomic_write(path, html, force=force)
    return {"path": str(out), "bytes": len(html.encode("utf-8")), "images": images,
            "seconds": time.perf_counter() - t0}

def evidence_from_verify(*, V_original: np.ndarray, F_original: np.ndarray,
                         V_suspect: np.ndarray, F_suspect: np.ndarray, key: Any, result: Any,
                         V_marked: np.ndarray | None = None,
                         files: dict[str, str | os.PathLike | None] | None = None
                         ) -> dict[str, Any]:
    """The fields of ``render_report`` for one verification (see ``report_from_verify``)."""
    sr = soft_readings(V_original, F_original, V_suspect, F_suspect, key)
    hashes, names = {}, {}
    for what, p in (files or {}).items():
        if p is not None and Path(p).is_file():
            hashes[what] = file_sha256(p)
            names[what] = Path(p).name
    disp = None
    if V_marked is not None:
        disp = vertex_displacement(V_original, V_marked)
    return dict(
        result=result.to_dict(), V_original=V_original, F_original=F_original,
        V_suspect_registered=sr["V_registered"], F_suspect=sr["F_registered"],
        displacement=disp, responses=result.responses, soft_bits=sr["soft"],
        watermark=key.watermark, hashes=hashes, key_digest=key.to_dict()["digest"],
        parameters=key_parameters(key), registration=sr["registration"], files=names)


def report_from_verify(path: str | os.PathLike, *, V_original: np.ndarray,
                       F_original: np.ndarray, V_suspect: np.ndarray, F_suspect: np.ndarray,
                       key: Any, result: Any, V_marked: np.ndarray | None = None,
                       files: dict[str, str | os.PathLike | None] | None = None,
                       force: bool = False) -> dict[str, Any]:
    """The whole report in one call, for the front ends (CLI ``verify --report``, the
    pymeshlab filter ``verify_watermark(report_path=)``).

    V_original/F_original, V_suspect/F_suspect: the arrays that were verified (the
    suspect as loaded, before registration). key: the ``Key``; result: the
    ``VerifyResult`` of ``meshmark.verify`` on exactly these arrays. V_marked: (m, 3)
    the marked original, if at hand (heat map). files: {"original", "suspect", "key":
    path} — hashed (SHA-256) and named in the record; missing entries are left out.
    force: replace an existing report. Returns ``write_report``'s summary.
    """
    check_target(path, force=force)  # before the soft readings are recomputed
    return write_report(path, force=force, **evidence_from_verify(
        V_original=V_original, F_original=F_original, V_suspect=V_suspect,
        F_suspect=F_suspect, key=key, result=result, V_marked=V_marked, files=files))
