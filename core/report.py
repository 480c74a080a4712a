"""Evidence a person can read: the HTML verification report, the embed preview and the
distortion an embedding caused.

``write_report`` writes ONE self-contained HTML file (no external URL: the figures are
base64 PNG data URIs, the style and a tiny self-check script are inline, and a
Content-Security-Policy forbids loading anything else) from the Jinja2 template
``templates/report.html.j2`` with autoescaping on — the decoded message and file names
come from untrusted files and must never become markup.

Figures are drawn by matplotlib's Agg backend as orthographic projections on the two
main PCA axes of the original (painter's algorithm over the triangles; a point cloud
for meshes beyond ``MAX_DRAWN_FACES``). jinja2 and matplotlib are imported inside the
functions, so ``import meshmark`` needs neither (extra ``meshmark[report]``).

``soft_readings`` recomputes, for the report, what ``meshmark.verify`` saw — the aligned
suspect, the per-bit soft readings and the pose — through the very functions verify
calls (``align_suspect``, ``extract_soft``), since ``VerifyResult`` keeps only the hard
bits.
"""

from __future__ import annotations

import base64
import datetime as _dt
import hashlib
import io
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .atomic import atomic_write
from .errors import MeshmarkError
from .mesh import bbox_diagonal, face_normals, referenced_mask, validate_mesh

__all__ = ["embed_distortion", "file_sha256", "key_parameters", "render_preview",
           "report_from_verify", "soft_readings", "write_report"]

#: Beyond this many triangles the figures draw vertices as points (drawing polygons one
#: by one in matplotlib costs ~10 µs each).
MAX_DRAWN_FACES = 200_000
#: Samples of the surface for the MRMS-like distance: clip(3 × faces, MIN, MAX).
MIN_SAMPLES, MAX_SAMPLES = 30_000, 300_000
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_TEMPLATE = "report.html.j2"


# --------------------------------------------------------------------------- inputs


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _rotation_angle(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def soft_readings(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
                  F_suspect: np.ndarray, key: Any) -> dict[str, Any]:
    """What verify saw, for the report.

    Returns {"soft": (k,) soft bit readings (units of α; sign = the hard bit),
    "V_registered": (n, 3) the suspect's vertices in the original's frame, "F_registered":
    (u, 3) its faces (the pair to picture), "V_aligned": (m, 3) the suspect resampled on
    the original's vertices (what was read), "missing": (m,) bool vertices of the
    original not found in the suspect, "registration": {method, scale, rotation_deg,
    rotation (3×3 list), translation, rms, rms_percent}}.
    """
    from .mesh import validate_mesh as _vm
    from .pose import umeyama
    from .schemes import get_scheme
    from .watermark import align_suspect, extract_soft, spectral_frame

    V0, F0 = _vm(V_original, F_original)
    Vs, Fs = _vm(V_suspect, F_suspect)
    sch = get_scheme(key.scheme)
    frame = spectral_frame(V0, F0, key.labels, sch, key.band)
    V_hat, missing, info = align_suspect(V0, F0, Vs, Fs)
    soft = extract_soft(sch, key, V0, F0, V_hat, missing, frame,
                        tangential=info.get("method") != "icp+remesh")
    used = referenced_mask(F0, len(V0))
    if info.get("method") == "correspondence":
        s, R, t = umeyama(V0[used], Vs[used])   # suspect ≈ s R x + t
        V_reg = V_hat                           # same connectivity: the suspect itself
    else:
        from .registration import register_to

        reg = register_to(Vs, Fs, V0, F0)        # deterministic: the one verify ran
        s, R, t = reg.scale, reg.rotation, reg.translation
        # the suspect's own vertices and faces in the original's frame: V_hat fills the
        # missing (cropped) vertices with placeholders and would picture what is not there
        V_reg = reg.V
    diag = bbox_diagonal(V0, used)
    rms = float(info.get("rms", np.sqrt(((V_hat[used & ~missing] - V0[used & ~missing]) ** 2)
                                        .sum(axis=1).mean())))
    reg_info = {**{k: v for k, v in info.items() if isinstance(v, str | int | float)},
                "scale": float(s), "rotation_deg": _rotation_angle(np.asarray(R)),
                "rotation": np.asarray(R).round(6).tolist(),
                "translation": np.asarray(t, dtype=float).round(9).tolist(),
                "rms": rms, "rms_percent": 100.0 * rms / diag if diag > 0 else 0.0}
    return {"soft": np.asarray(soft, dtype=np.float64), "V_registered": V_reg,
            "F_registered": Fs, "V_aligned": V_hat, "missing": missing,
            "registration": reg_info}


# --------------------------------------------------------------------------- distortion


def _surface_samples(V: np.ndarray, F: np.ndarray, n: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic area-uniform points (the scheme of meshlab_filters.distance, so the
    two MRMS values are comparable): systematic sampling of the cumulative area.

    Returns (P (n, 3), triangle (n,), barycentric weights (n, 3))."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    cdf = np.cumsum(area)
    q = (np.arange(n) + 0.5) * (cdf[-1] / n)
    tri = np.minimum(np.searchsorted(cdf, q, side="right"), len(F) - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u1 = np.clip(np.where(area[tri] > 0, (q - (cdf[tri] - area[tri])) / area[tri], 0.5),
                     0, 1)
    u2 = (np.arange(n) * _GOLDEN) % 1.0
    s = np.sqrt(u1)
    bary = np.stack([1 - s, s * (1 - u2), s * u2], axis=1)
    P = bary[:, :1] * A[tri] + bary[:, 1:2] * B[tri] + bary[:, 2:] * C[tri]
    return P, tri, bary


def embed_distortion(V: np.ndarray, V_w: np.ndarray, F: np.ndarray, *, msdm2: bool = True
                     ) -> dict[str, Any]:
    """How much an embedding moved the surface, against the original.

    Args:
        V: (m, 3) original positions; V_w: (m, 3) marked positions; F: (t, 3) triangles.
        msdm2: also compute MSDM2 (``meshmark.msdm2.msdm2``, Lavoué 2011; ~1 s per 10⁴
            vertices).

    Returns {"mrms_percent": max of the two one-sided RMS surface distances (area-uniform
    samples → closest point on the other surface, ``meshmark.msdm2.closest_points``), % of
    the original's bbox diagonal — the benchmark's MRMS, computed without pymeshlab;
    "hausdorff_percent": the largest sampled distance, %; "max_displacement_percent" and
    "rms_displacement_percent": vertex displacement |V_w − V| over the referenced
    vertices, %; "msdm2": in [0, 1] (0 = identical) or None; "samples": per side;
    "method": a one-line description}.
    """
    from .msdm2 import closest_points

    V, F = validate_mesh(V, F)
    V_w, _ = validate_mesh(V_w, F)
    if V_w.shape != V.shape:
        raise MeshmarkError(f"marked mesh has {len(V_w)} vertices, the original {len(V)}")
    used = referenced_mask(F, len(V))
    diag = bbox_diagonal(V, used)
    n = int(np.clip(3 * len(F), MIN_SAMPLES, MAX_SAMPLES))
    one_sided = []
    worst = 0.0
    for A, B in ((V, V_w), (V_w, V)):
        P, tri, bary = _surface_samples(A, F, n)
        Q, _, _ = closest_points(P, B, F)
        # both meshes share F, so the same barycentric point of the other mesh bounds the
        # distance from above; closest_points' candidate search can miss the true nearest
        # triangle on slivers (measured on cow: a 0.27 % "Hausdorff" for a 0.13 % move)
        twin = (bary[:, :, None] * B[F[tri]]).sum(axis=1)
        d = np.minimum(np.linalg.norm(P - Q, axis=1), np.linalg.norm(P - twin, axis=1))
        one_sided.append(float(np.sqrt((d ** 2).mean())))
        worst = max(worst, float(d.max()))
    disp = np.linalg.norm(V_w - V, axis=1)[used]
    out: dict[str, Any] = {
        "mrms_percent": 100.0 * max(one_sided) / diag,
        "hausdorff_percent": 100.0 * worst / diag,
        "max_displacement_percent": 100.0 * float(disp.max()) / diag,
        "rms_displacement_percent": 100.0 * float(np.sqrt((disp ** 2).mean())) / diag,
        "msdm2": None,
        "samples": n,
        "method": "MRMS = max of the two one-sided RMS point-to-surface distances over "
                  f"{n} area-uniform samples per side (numpy/scipy, no pymeshlab)",
    }
    if msdm2:
        from .msdm2 import msdm2 as _msdm2

        out["msdm2"] = float(_msdm2(V, F, V_w, F))
    return out


# --------------------------------------------------------------------------- drawing


def _frame(V: np.ndarray, used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and PCA axes (rows: largest, second, third spread) of the used vertices."""
    P = V[used]
    c = P.mean(axis=0)
    _, _, Wt = np.linalg.svd(P - c, full_matrices=False)
    # a fixed sign per axis (largest |component| positive) so two runs draw alike
    Wt = Wt * np.sign(Wt[np.arange(3), np.abs(Wt).argmax(axis=1)])[:, None]
    if np.linalg.det(Wt) < 0:
        Wt[2] = -Wt[2]
    return c, Wt


def _draw_mesh(ax, V: np.ndarray, F: np.ndarray, c: np.ndarray, axes: np.ndarray,
               values: np.ndarray | None = None, *, color=(0.75, 0.75, 0.78),
               cmap: str = "inferno", vmax: float | None = None, alpha: float = 1.0,
               back: bool = False):
    """Orthographic view along the third PCA axis (from the back with ``back``).

    Triangles are sorted far to near (painter's algorithm) and lit by a head-on light;
    with ``values`` (m,) each triangle takes the colour of its mean value instead.
    Returns the ScalarMappable of the colours (or None).
    """
    import matplotlib as mpl
    from matplotlib.collections import PolyCollection

    sgn = -1.0 if back else 1.0
    X = (V - c) @ axes.T
    X[:, 0] *= sgn
    X[:, 2] *= sgn
    F = np.asarray(F, dtype=np.int64)
    if len(F) > MAX_DRAWN_FACES:
        used = np.unique(F)
        order = used[np.argsort(X[used, 2])]
        col = None if values is None else values[order]
        sc = ax.scatter(X[order, 0], X[order, 1], s=0.3, c=col if col is not None else
                        [color], cmap=cmap, vmin=0, vmax=vmax, alpha=alpha, linewidths=0)
        return sc if values is not None else None
    n = face_normals(X, F)
    nn = np.linalg.norm(n, axis=1)
    lam = np.abs(np.divide(n[:, 2], nn, out=np.zeros(len(F)), where=nn > 0))
    shade = 0.35 + 0.65 * lam
    order = np.argsort(X[F].mean(axis=1)[:, 2])  # far (small z) first
    F = F[order]
    shade = shade[order]
    sm = None
    if values is None:
        rgb = np.asarray(mpl.colors.to_rgb(color))[None, :] * shade[:, None]
    else:
        norm = mpl.colors.Normalize(0.0, vmax if vmax else float(values.max()) or 1.0)
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
        rgb = sm.to_rgba(values[F].mean(axis=1))[:, :3] * (0.55 + 0.45 * shade[:, None])
    rgba = np.hstack([np.clip(rgb, 0, 1), np.full((len(F), 1), alpha)])
    ax.add_collection(PolyCollection(X[F][:, :, :2], facecolors=rgba, edgecolors="none",
                                     antialiaseds=False))
    ax.autoscale_view()
    return sm


def _finish(ax, title: str) -> None:
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    ax.set_title(title, fontsize=10)


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)  # no display: always the raster backend
    import matplotlib.pyplot as plt

    return plt


def _heat_figure(V: np.ndarray, F: np.ndarray, displacement: np.ndarray, title: str):
    plt = _pyplot()
    used = referenced_mask(F, len(V))
    diag = bbox_diagonal(V, used)
    c, axes = _frame(V, used)
    pct = 100.0 * np.asarray(displacement, dtype=np.float64) / diag
    vmax = float(np.percentile(pct[used], 99.5)) or float(pct.max()) or 1.0
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.6))
    sm = None
    for ax, back, name in ((axs[0], False, "front"), (axs[1], True, "back")):
        sm = _draw_mesh(ax, V, F, c, axes, pct, vmax=vmax, back=back) or sm
        _finish(ax, name)
    if sm is not None:
        cb = fig.colorbar(sm, ax=axs, shrink=0.8, pad=0.02)
        cb.set_label("displacement, % of the bounding-box diagonal")
    fig.suptitle(title, fontsize=11, y=0.93)
    return fig


def render_preview(path_png: str | os.PathLike, V: np.ndarray, F: np.ndarray,
                   displacement: np.ndarray, *, force: bool = False) -> Path:
    """Heat map PNG of a watermark's displacement on the original (``embed --preview``).

    V: (m, 3) original positions; F: (t, 3); displacement: (m,) |V_w − V| in mesh units
    (drawn as % of the bounding-box diagonal; colour scale clipped at the 99.5th
    percentile). Front and back orthographic views along the mesh's thinnest PCA axis.
    Written atomically; refuses to overwrite unless ``force``.
    """
    V, F = validate_mesh(V, F)
    d = np.asarray(displacement, dtype=np.float64)
    if d.shape != (len(V),) or not np.all(np.isfinite(d)):
        raise MeshmarkError(f"displacement must be ({len(V)},) finite values, got {d.shape}")
    fig = _heat_figure(V, F, d, f"Where the watermark sits (largest move: "
                                f"{100 * d.max() / bbox_diagonal(V):.3g} % of the diagonal)")
    return atomic_write(path_png, _png(fig), force=force)


def _views_figure(V0, F0, Vs, Fs):
    plt = _pyplot()
    used = referenced_mask(F0, len(V0))
    c, axes = _frame(V0, used)
    fig, axs = plt.subplots(1, 3, figsize=(12, 4.4))
    _draw_mesh(axs[0], V0, F0, c, axes)
    _finish(axs[0], "original")
    _draw_mesh(axs[1], Vs, Fs, c, axes, color=(0.85, 0.6, 0.35))
    _finish(axs[1], "suspect, registered onto the original")
    # overlay: the original as a surface, the suspect's vertices as dots on top of it, so
    # that neither hides the other; a dot off the blue surface is a misregistration
    _draw_mesh(axs[2], V0, F0, c, axes, color=(0.55, 0.7, 0.95))
    X = (Vs[np.unique(Fs)] - c) @ axes.T
    axs[2].scatter(X[:, 0], X[:, 1], s=1.2, c="#d35400", alpha=0.8, linewidths=0)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    axs[2].legend(handles=[Patch(color=(0.55, 0.7, 0.95), label="original surface"),
                           Line2D([], [], ls="", marker="o", ms=4, color="#d35400",
                                  label="suspect vertices")], loc="lower right", fontsize=8)
    _finish(axs[2], "overlay (blue: original, orange dots: suspect)")
    for ax in axs[1:]:
        ax.set_xlim(axs[0].get_xlim())
        ax.set_ylim(axs[0].get_ylim())
    return fig


def _null_figure(responses: np.ndarray, observed: float, threshold: float | None, k: int):
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 3.4))
    r = np.asarray(responses, dtype=np.float64)
    # k ±1 bits give correlations on a grid of step ≈ 2/k: one bin per grid value
    bins = np.arange(-1 - 1 / k, 1 + 1.5 / k, 2 / k) if 0 < k <= 80 else np.linspace(-1, 1, 81)
    ax.hist(r, bins=bins, color="#8a9bb0",
            label=f"{len(r)} random keys (no watermark)")
    ax.axvline(observed, color="#c0392b", lw=2.5, label=f"this key: {observed:.3f}")
    if threshold is not None:
        ax.axvline(threshold, color="#555", ls="--", lw=1, label=f"paper threshold {threshold:g}")
    ax.set_xlim(-1.05, 1.05)
    ax.set_xlabel("correlation of the read bits with a key's watermark")
    ax.set_ylabel("number of keys")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("The detector's reading against what unrelated keys give", fontsize=10)
    return fig


def _bits_figure(soft: np.ndarray | None, hard: np.ndarray, watermark: np.ndarray | None):
    plt = _pyplot()
    k = len(hard)
    fig, ax = plt.subplots(figsize=(10, 3.0))
    x = np.arange(k)
    if watermark is not None:
        y = (soft if soft is not None else hard.astype(float)) * watermark
        ok = np.sign(hard) == np.sign(watermark)
        ax.bar(x, y, color=np.where(ok, "#2e8b57", "#c0392b"), width=0.8)
        ax.set_ylabel("reading × key bit" if soft is not None else "bit agrees (+1) / not (−1)")
        ax.set_title(f"Per-bit readings: {int(ok.sum())} of {k} bits agree with the key "
                     "(green above zero = agrees)", fontsize=10)
    else:
        y = soft if soft is not None else hard.astype(float)
        ax.bar(x, y, color=np.where(y >= 0, "#4a78b5", "#b58a4a"), width=0.8)
        ax.set_ylabel("soft reading" if soft is not None else "hard bit")
        ax.set_title(f"Per-bit readings ({k} bits)", fontsize=10)
    ax.axhline(0, color="#333", lw=0.8)
    ax.set_xlabel("bit")
    ax.set_xlim(-1, k)
    return fig


# --------------------------------------------------------------------------- words


def _one_in(p: float) -> str:
    if p <= 0:
        return "less than 1 in 10³⁰⁸"
    n = 1.0 / p
    for size, word in ((1e12, "trillion"), (1e9, "billion"), (1e6, "million")):
        if n >= size and n < 1e15:
            return f"about 1 in {n / size:.3g} {word}"
    if n >= 1e15:
        return f"about 1 in 10^{math.log10(n):.0f}"
    return f"about 1 in {n:,.0f}" if n >= 10 else f"{100 * p:.3g} %"


def _explain(result: dict[str, Any]) -> dict[str, str]:
    present = bool(result.get("present"))
    p = result.get("false_alarm_probability", result.get("false_positive_probability"))
    rule = result.get("decision_rule")
    if present:
        verdict = "The watermark of this key IS present in the suspect mesh."
    else:
        verdict = "The watermark of this key was NOT found in the suspect mesh."
    words = ""
    if p is not None:
        p = float(p)
        words = (f"If the suspect had never been marked with this key, a reading at least "
                 f"this strong would occur by pure chance with probability {p:.3g} "
                 f"({_one_in(p)}). ")
        if present:
            words += ("That chance is so small that the reading is evidence the key's "
                      "watermark is in the suspect.")
        else:
            words += ("That is not small enough to be evidence: unmarked meshes produce "
                      "such readings too.")
    if rule:
        words += f" Decision rule: {rule}."
    return {"verdict": verdict, "probability": words}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return str(v)


# --------------------------------------------------------------------------- the report


def write_report(path: str | os.PathLike, *, result: dict[str, Any],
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
                 date: str | None = None,
                 force: bool = False) -> dict[str, Any]:
    """Write the self-contained HTML verification report.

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
        force: overwrite an existing report.

    Returns {"path", "bytes", "images", "seconds"}. Written atomically.
    """
    import jinja2

    t0 = time.perf_counter()
    V0, F0 = validate_mesh(V_original, F_original)
    figures: list[dict[str, str]] = []

    def add(fig, title: str, caption: str) -> None:
        figures.append({"title": title, "caption": caption,
                        "src": "data:image/png;base64," + base64.b64encode(_png(fig))
                        .decode("ascii")})

    if V_suspect_registered is not None:
        Vs, Fs = validate_mesh(V_suspect_registered,
                               F_original if F_suspect is None else F_suspect)
        add(_views_figure(V0, F0, Vs, Fs), "Original and suspect",
            "Both meshes seen from the same direction (along the original's thinnest axis) "
            "after the suspect was moved, turned and scaled onto the original. If they "
            "overlap, the comparison below compares like with like.")
    if displacement is not None:
        d = np.asarray(displacement, dtype=np.float64)
        if d.shape != (len(V0),):
            raise MeshmarkError(f"displacement must have one value per original vertex "
                                f"({len(V0)}), got {d.shape}")
        add(_heat_figure(V0, F0, d, "Watermark displacement on the original"),
            "Where the watermark sits",
            "Where the watermark moved the original's surface, and by how much (bright = "
            "more), in percent of the model's bounding-box diagonal. Front and back views.")
    hard = np.array([1 if c == "1" else -1 for c in str(result.get("extracted", ""))])
    if responses is not None and len(responses):
        add(_null_figure(np.asarray(responses), float(result.get("correlation", 0.0)),
                         result.get("threshold"), int(result.get("bits", len(hard)))),
            "The reading against chance",
            "Grey: how well the bits read from the suspect match the watermarks of "
            f"{len(responses)} random keys that were never used — what chance gives. Red: "
            "the match with this key. A red line far to the right of every grey bar means "
            "the match is not a coincidence.")
    if len(hard):
        wm = None if watermark is None else np.where(np.asarray(watermark) > 0, 1, -1)
        soft = None if soft_bits is None else np.asarray(soft_bits, dtype=np.float64)
        add(_bits_figure(soft, hard, wm), "Bit by bit",
            "Each bar is one bit of the watermark as read from the suspect. "
            + ("Green bars above zero agree with the key; their height says how clearly."
               if wm is not None else ""))
    words = _explain(result)
    record: list[tuple[str, str]] = []
    names = files or {}
    for what in ("original", "suspect", "key"):
        if hashes and what in hashes:
            label = f"SHA-256 of the {what}" + (f" ({names[what]})" if what in names else "")
            record.append((label, hashes[what]))
    if key_digest:
        record.append(("key digest (SHA-256 of its contents)", key_digest))
    for k_, v in (parameters or {}).items():
        record.append((f"parameter: {k_}", _fmt(v)))
    reg = registration if registration is not None else result.get("registration") or {}
    for k_, v in reg.items():
        record.append((f"registration: {k_}", _fmt(v)))
    for k_ in ("scheme", "bits", "bit_errors", "correlation", "threshold",
               "false_positive_probability", "statistic", "false_alarm_probability",
               "decision_rule", "message_crc_ok", "missing_fraction", "response_count",
               "response_max"):
        if k_ in result:
            record.append((k_.replace("_", " "), _fmt(result[k_])))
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
    out = atomic_write(path, html, force=force)
    return {"path": str(out), "bytes": len(html.encode("utf-8")), "images": len(figures),
            "seconds": time.perf_counter() - t0}


def key_parameters(key: Any) -> dict[str, Any]:
    """The key's public parameters for the record (never the seed or the labels)."""
    params: dict[str, Any] = {"scheme": key.scheme, "bits": key.bits,
                              "strength (fraction of the diagonal)": key.strength,
                              "alpha (mesh units)": key.alpha, "patch size": key.patch_size,
                              "band": key.band, "sub-meshes": key.n_patches,
                              "tangent gain": key.tangent,
                              "adaptive strength": key.adaptive is not None,
                              "message payload": key.message is not None,
                              "key created": key.created, "key software": key.software}
    if isinstance(key.extra.get("welded"), dict):
        w = key.extra["welded"]
        params["welded"] = f"{w.get('vertices')} → {w.get('welded_vertices')} vertices"
    return params


def report_from_verify(path: str | os.PathLike, *, V_original: np.ndarray,
                       F_original: np.ndarray, V_suspect: np.ndarray, F_suspect: np.ndarray,
                       key: Any, result: Any, V_marked: np.ndarray | None = None,
                       files: dict[str, str | os.PathLike] | None = None,
                       force: bool = False) -> dict[str, Any]:
    """The whole report in one call, for the front ends (CLI ``verify --report``, the
    pymeshlab filter, Blender's *Save Report*).

    V_original/F_original, V_suspect/F_suspect: the arrays that were verified (the
    suspect as loaded, before registration). key: the ``Key``; result: the
    ``VerifyResult`` of ``meshmark.verify`` on exactly these arrays. V_marked: (m, 3)
    the marked original, if at hand (heat map). files: {"original", "suspect", "key":
    path} — hashed (SHA-256) and named in the record; missing entries are left out.
    """
    sr = soft_readings(V_original, F_original, V_suspect, F_suspect, key)
    hashes, names = {}, {}
    for what, p in (files or {}).items():
        if p is not None and Path(p).is_file():
            hashes[what] = file_sha256(p)
            names[what] = Path(p).name
    disp = None
    if V_marked is not None:
        disp = np.linalg.norm(np.asarray(V_marked, dtype=np.float64)
                              - np.asarray(V_original, dtype=np.float64), axis=1)
    return write_report(
        path, result=result.to_dict(), V_original=V_original, F_original=F_original,
        V_suspect_registered=sr["V_registered"], F_suspect=sr["F_registered"],
        displacement=disp, responses=result.responses, soft_bits=sr["soft"],
        watermark=key.watermark, hashes=hashes, key_digest=key.to_dict()["digest"],
        parameters=key_parameters(key), registration=sr["registration"], files=names,
        force=force)
