"""The report's pictures (matplotlib, Agg backend), and the embed preview.

Orthographic projections on the two main PCA axes of the original (painter's algorithm
over the triangles; a point cloud for meshes beyond ``MAX_DRAWN_FACES``): the heat map
of the watermark's displacement, original and suspect after registration, the
detector's statistic against its null distribution, the per-bit readings. matplotlib is
imported inside the functions, so ``import meshmark.report`` does not need it.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ..errors import MeshmarkError
from ..files import atomic_write, check_target
from ..mesh import bbox_diagonal, face_normals, referenced_mask, validate_mesh

__all__ = ["MAX_DRAWN_FACES", "bits_figure", "heat_colors", "heat_figure", "null_figure", "png",
           "preview_png", "render_preview", "views_figure"]

#: Beyond this many triangles the figures draw vertices as points (drawing polygons one
#: by one in matplotlib costs ~10 µs each).
MAX_DRAWN_FACES = 200_000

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


def png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _pyplot():
    try:
        import matplotlib
    except ImportError:  # the report extra is optional: say how to get it, in one line
        raise MeshmarkError("pictures need matplotlib: pip install 'meshmark[report]'"
                            ) from None

    matplotlib.use("Agg", force=True)  # no display: always the raster backend
    import matplotlib.pyplot as plt

    return plt


def heat_figure(V: np.ndarray, F: np.ndarray, displacement: np.ndarray, title: str):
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


#: matplotlib's "inferno" (the report's heat map) at 0, 1/8, ..., 1, sRGB: heat_colors
#: interpolates it without matplotlib.
_INFERNO = np.array([
    [0.001462, 0.000466, 0.013866], [0.129285, 0.047293, 0.290788],
    [0.341500, 0.062325, 0.429425], [0.540920, 0.134729, 0.415123],
    [0.735683, 0.215906, 0.330245], [0.894305, 0.353399, 0.193584],
    [0.978422, 0.557937, 0.034931], [0.974638, 0.797692, 0.206332],
    [0.988362, 0.998364, 0.644924]])


def heat_colors(V: np.ndarray, F: np.ndarray, displacement: np.ndarray, *,
                linear: bool = False) -> np.ndarray:
    """(m, 4) RGBA in [0, 1] per vertex: the report's heat map of a displacement as vertex
    colours (numpy only; Blender's heat-map colour attribute).

    Same scale as ``heat_figure``: 0 → dark, the 99.5th percentile of the referenced
    vertices' displacement and above → bright (matplotlib's "inferno", interpolated);
    unreferenced vertices are dark. ``linear``: linear-light values (Blender's float
    colour attributes) instead of sRGB.
    """
    V, F = validate_mesh(V, F)
    d = np.asarray(displacement, dtype=np.float64)
    if d.shape != (len(V),) or not np.all(np.isfinite(d)):
        raise MeshmarkError(f"displacement must be ({len(V)},) finite values, got {d.shape}")
    used = referenced_mask(F, len(V))
    d = np.where(used, d, 0.0)
    vmax = float(np.percentile(d[used], 99.5)) if used.any() else 0.0
    vmax = vmax or float(d.max()) or 1.0
    x = np.clip(d / vmax, 0.0, 1.0) * (len(_INFERNO) - 1)
    i = np.minimum(x.astype(np.int64), len(_INFERNO) - 2)
    t = (x - i)[:, None]
    rgb = (1.0 - t) * _INFERNO[i] + t * _INFERNO[i + 1]
    if linear:
        rgb = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    return np.hstack([rgb, np.ones((len(V), 1))])


def preview_png(V: np.ndarray, F: np.ndarray, displacement: np.ndarray) -> bytes:
    """PNG bytes of the heat map of a watermark's displacement on the original.

    V: (m, 3) original positions; F: (t, 3); displacement: (m,) |V_w − V| in mesh units
    (drawn as % of the bounding-box diagonal; colour scale clipped at the 99.5th
    percentile). Front and back orthographic views along the mesh's thinnest PCA axis.
    """
    V, F = validate_mesh(V, F)
    d = np.asarray(displacement, dtype=np.float64)
    if d.shape != (len(V),) or not np.all(np.isfinite(d)):
        raise MeshmarkError(f"displacement must be ({len(V)},) finite values, got {d.shape}")
    fig = heat_figure(V, F, d, f"Where the watermark sits (largest move: "
                               f"{100 * d.max() / bbox_diagonal(V):.3g} % of the diagonal)")
    return png(fig)


def render_preview(path_png: str | os.PathLike, V: np.ndarray, F: np.ndarray,
                   displacement: np.ndarray, *, force: bool = False) -> Path:
    """Write ``preview_png`` to ``path_png`` (``embed --preview``), atomically; refuses
    to overwrite unless ``force``."""
    check_target(path_png, force=force)  # before drawing
    return atomic_write(path_png, preview_png(V, F, displacement), force=force)


def views_figure(V0, F0, Vs, Fs):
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


def null_figure(responses: np.ndarray, observed: float, threshold: float | None, k: int):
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


def bits_figure(soft: np.ndarray | None, hard: np.ndarray, watermark: np.ndarray | None):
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

