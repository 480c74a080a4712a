"""Evidence a person can read: the HTML verification report, the embed preview and the
distortion an embedding caused (issue 15).

Optional like ``meshmark.evaluation``: it needs jinja2 and matplotlib (extra
``meshmark[report]``), imported inside the functions, so ``import meshmark.report`` does
not; the Blender extension bundles it with jinja2 and matplotlib as wheels (Blender's own
Python has neither). By role:

* ``evidence`` — what verify saw (``soft_readings``), the key's public parameters, the
  words of the verdict, file hashes;
* ``distortion`` — ``embed_distortion`` (MRMS and MSDM2 against the original),
  ``mrms_budget`` (numpy MRMS budget, Blender's ``max_mrms``), ``vertex_displacement``;
* ``figures`` — the matplotlib pictures and ``render_preview`` (``embed --preview``);
  ``heat_colors`` (numpy only: the heat map's colours per vertex, Blender's heat map);
* ``html`` — the template, ``write_report`` and ``report_from_verify`` (one call for the
  front ends).
"""

import importlib.util

from ..errors import MeshmarkError
from .distortion import (
    MSDM2_MAX_VERTICES,
    embed_distortion,
    mrms_budget,
    mrms_percent,
    vertex_displacement,
)
from .evidence import file_sha256, key_parameters, soft_readings
from .figures import MAX_DRAWN_FACES, heat_colors, preview_png, render_preview
from .html import evidence_from_verify, render_report, report_from_verify, write_report

__all__ = ["MAX_DRAWN_FACES", "MSDM2_MAX_VERTICES", "embed_distortion", "require",
           "evidence_from_verify", "file_sha256", "heat_colors", "key_parameters",
           "mrms_budget", "mrms_percent", "preview_png", "render_preview", "render_report",
           "report_from_verify", "soft_readings", "unavailable", "vertex_displacement",
           "write_report"]


def require(*modules: str) -> None:
    """Fail in one line, before any work, when an optional library is missing (a front
    end calls it for ``--report``: jinja2 + matplotlib; ``--preview``: matplotlib)."""
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise MeshmarkError(f"{' and '.join(missing)} needed: pip install 'meshmark[report]'")


def unavailable() -> str:
    """Why the HTML report cannot be made in this Python ('' when it can): jinja2 and
    matplotlib are imported for real (a wheel may be present but fail to load, e.g. built
    for another Python). Blender's Save Report asks before the work."""
    try:
        import jinja2  # noqa: F401
        import matplotlib  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any failure to load is the answer
        return f"{type(exc).__name__}: {exc}"
    return ""
