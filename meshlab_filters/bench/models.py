"""Models of the benchmark and the paper's published numbers (for reference columns).

A *model id* is the stem of a file in the shared mesh folder (``cow``, ``camel``, …),
optionally followed by ``@N``: the mesh simplified to N faces by quadric edge collapse
(the paper's table 4 rule for large models, "first simplified to 10,000 faces").

The ``PAPER_*`` dicts copy the numbers printed in Wang et al.'s paper
(/work/shared/paper/spectral-mesh-watermarking-2009.md), keyed by our model stem, so the
tables can print them beside the measured ones. Each row says which table it comes from.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

from meshlab_filters.attacks import run_attack
from meshlab_filters.io import load_mesh
from meshmark.errors import MeshmarkError

#: Where the shared meshes live: ``<project root>/../shared/meshes``.
MESHES_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"

#: The paper's model name -> our shared mesh stem (paper §4.3 uses these six).
PAPER_MODELS: dict[str, str] = {
    "Camel": "camel",
    "Elephant": "elephant",
    "Bunny": "stanford-bunny",
    "Cow": "cow",
    "Rocker-arm": "rocker-arm",
    "Hand": "hand_closed",
}

#: Paper table 1: (vertices, faces) of the paper's version of each model.
PAPER_TABLE1: dict[str, tuple[int, int]] = {
    "camel": (4001, 8050),
    "stanford-bunny": (20100, 39999),
    "decimated-max": (5040, 10067),
    "elephant": (4067, 7999),
    "cow": (2903, 5804),
    "rocker-arm": (10000, 20000),
    "hand_closed": (10113, 19801),
}

#: Faces the paper simplified its large models to before the compression attack (table 4).
PAPER_SIMPLIFY_FACES = 10000

#: Paper table 2 (umbrella smoothing, λ = 1): model -> [(iterations, proposed, [21], [6])].
#: [21] is Cayre et al. (our ``cayre``), [6] is Ohbuchi et al. (our ``ohbuchi``).
PAPER_TABLE2: dict[str, list[tuple[int, float, float, float]]] = {
    "camel": [(11, 1.0, 0.6831, 0.5164), (13, 1.0, -0.5222, -0.4229),
              (15, 0.8783, -0.9853, -0.6181)],
    "elephant": [(10, 1.0, 0.5146, 0.2), (12, 0.8783, 0.0667, -0.2437),
                 (15, 0.8783, -0.3333, -0.3333)],
    "stanford-bunny": [(10, 1.0, 0.6, 0.4667), (12, 1.0, 0.3333, -0.4472),
                       (15, 1.0, -0.2, -0.5164)],
    "cow": [(10, 1.0, 0.6831, 0.3333), (15, 0.8783, 0.0, 0.0667),
            (18, 0.7746, -0.5164, -0.7746)],
    "rocker-arm": [(10, 1.0, 0.8783, 0.8783), (13, 1.0, -0.5164, -0.7333),
                   (15, 0.8783, -0.7333, -0.8704)],
    "hand_closed": [(35, 1.0, 0.8704, 0.7454), (40, 1.0, 0.7746, 0.6202),
                    (45, 1.0, 0.7454, 0.6)],
}

#: Paper table 3 (additive Gaussian noise): model -> [(σ², proposed, [21], [6])]. The
#: rocker-arm's first level is printed 0.095 in the paper (likely 0.0095); copied as printed.
PAPER_TABLE3: dict[str, list[tuple[float, float, float, float]]] = {
    "camel": [(0.013, 1.0, 0.8783, 0.8783), (0.015, 0.8783, 0.8783, 0.8704),
              (0.017, 0.8704, 0.8704, 0.8704)],
    "elephant": [(0.0095, 1.0, 1.0, 0.8783), (0.011, 0.8783, 0.8704, 0.7333),
                 (0.013, 0.7333, 0.7454, 0.7333)],
    "stanford-bunny": [(0.013, 1.0, 1.0, 0.8783), (0.015, 0.8783, 1.0, 0.8704),
                       (0.017, 0.8783, 0.8704, 0.7746)],
    "cow": [(0.0095, 1.0, 1.0, 1.0), (0.012, 0.8783, 0.8704, 1.0),
            (0.015, 0.7333, 0.7746, 0.8704)],
    "rocker-arm": [(0.095, 1.0, 1.0, 1.0), (0.012, 0.8783, 1.0, 0.8783),
                   (0.015, 0.8704, 0.8783, 0.8783)],
    "hand_closed": [(0.0095, 1.0, 1.0, 0.8783), (0.012, 0.8783, 0.8783, 0.8704),
                    (0.015, 0.5919, 0.6, 0.5222)],
}

#: Levels of table 3 read as printed typos: run at the corrected level, shown as printed.
PAPER_LEVEL_FIXES: dict[tuple[str, float], float] = {("rocker-arm", 0.095): 0.0095}

#: Paper table 4 (spectral compression): model -> [(basis functions kept, proposed, [21], [6])].
PAPER_TABLE4: dict[str, list[tuple[int, float, float, float]]] = {
    "camel": [(300, 1.0, 0.8783, 0.8783), (250, 0.8783, 0.7746, 0.6931),
              (200, 0.6831, 0.6, 0.5222)],
    "elephant": [(1700, 1.0, 0.6181, 0.8783), (1500, 1.0, 0.5164, 0.7746),
                 (1300, 0.7746, 0.4229, 0.6831)],
    "stanford-bunny": [(800, 1.0, 0.731, 0.8783), (600, 1.0, 0.5164, 0.8704),
                       (500, 0.8783, 0.3133, 0.5164)],
    "cow": [(500, 1.0, 0.7746, 0.5146), (400, 0.8783, 0.5164, 0.333),
            (300, 0.7746, 0.4229, 0.2582)],
    "rocker-arm": [(800, 1.0, 0.8783, 0.8783), (600, 1.0, 0.6831, 0.6831),
                   (500, 0.8783, 0.3587, 0.5164)],
    "hand_closed": [(1200, 1.0, 0.8783, 0.8783), (1000, 0.8783, 0.7333, 0.7333),
                    (800, 0.7746, 0.4667, 0.6181)],
}

#: Paper table 5 (smoothing then simplification): model -> (simplification rate %,
#: iterations, proposed, [21], [6]).
PAPER_TABLE5: dict[str, tuple[int, int, float, float, float]] = {
    "camel": (20, 9, 0.8783, 0.7746, 0.6541),
    "elephant": (30, 8, 1.0, 0.8704, 0.3456),
    "stanford-bunny": (35, 7, 1.0, 0.6, 0.522),
    "cow": (20, 9, 0.8783, 0.7746, 0.5146),
    "rocker-arm": (35, 8, 1.0, 0.8783, 0.8704),
    "hand_closed": (30, 25, 1.0, 1.0, 0.8783),
}

#: Paper table columns -> our scheme names.
PAPER_COLUMNS = {"proposed": "paper", "[21]": "cayre", "[6]": "ohbuchi"}


def mesh_path(stem: str) -> Path:
    """The shared mesh file whose name (without extension) is ``stem``."""
    if not MESHES_DIR.is_dir():
        raise MeshmarkError(f"shared mesh folder {MESHES_DIR} not found")
    for p in sorted(MESHES_DIR.iterdir()):
        if p.stem == stem and p.suffix.lower() in {".obj", ".off", ".ply", ".stl"}:
            return p
    raise MeshmarkError(f"no shared mesh named {stem!r} in {MESHES_DIR}")


def shared_stems() -> list[str]:
    """Stems of every mesh in the shared folder (all 20), sorted."""
    return sorted(p.stem for p in MESHES_DIR.iterdir()
                  if p.suffix.lower() in {".obj", ".off", ".ply", ".stl"})


def split_model(model: str) -> tuple[str, int | None]:
    """``"camel@10000"`` -> ("camel", 10000); ``"cow"`` -> ("cow", None)."""
    stem, _, faces = model.partition("@")
    return stem, (int(faces) if faces else None)


@lru_cache(maxsize=4)
def load_model(model: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, F) of a model id, simplified to the requested face count if it has ``@N``.

    Cached per process (each bench worker loads its meshes itself). Read-only arrays.
    """
    stem, faces = split_model(model)
    mesh = load_mesh(mesh_path(stem))
    V, F = np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)
    if faces is not None and len(F) > faces:
        removed = 100.0 * (1.0 - faces / len(F))
        V, F = run_attack("simplification", V, F, removed, seed=0)
    V.setflags(write=False)
    F.setflags(write=False)
    return V, F


def capped_model(stem: str, max_faces: int = PAPER_SIMPLIFY_FACES) -> str:
    """Model id of ``stem``, simplified to ``max_faces`` faces if it has more."""
    mesh = load_mesh(mesh_path(stem))
    return f"{stem}@{max_faces}" if len(mesh.F) > max_faces else stem


def paper_vertices_for(stem: str) -> int:
    """Vertex count of the paper's mesh as it entered the compression attack (table 4).

    Table 1's count, scaled to 10,000 faces for the models the paper simplified first.
    """
    m, t = PAPER_TABLE1[stem]
    if t > PAPER_SIMPLIFY_FACES:
        return int(round(m * PAPER_SIMPLIFY_FACES / t))
    return m


def scaled_basis(r_paper: int, stem: str, m_ours: int) -> int:
    """The paper's basis count scaled to our vertex count: round(r · m_ours / m_paper)."""
    return max(1, int(round(r_paper * m_ours / paper_vertices_for(stem))))
