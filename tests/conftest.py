"""Shared fixtures: the real meshes of ../shared/meshes and small meshes made in code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"


def shared_mesh(name: str) -> Path:
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {path} is not available")
    return path


def marked_copy(folder: Path, name: str, target: str, seed: int) -> Path:
    """Copy shared mesh ``name`` to folder/target and embed it with the CLI.

    Writes folder/marked.<ext> and folder/key.json; returns the folder.
    """
    from meshlab_filters.cli import main

    src = folder / target
    src.write_bytes(shared_mesh(name).read_bytes())
    assert main(["embed", str(src), str(folder / f"marked{src.suffix}"), "--key",
                 str(folder / "key.json"), "--seed", str(seed), "--quiet"]) == 0
    return folder


def grid_mesh(n: int = 30, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy n×n height-field grid: (V (n², 3), F (2(n−1)², 3))."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    z = 0.1 * np.sin(3 * x) * np.cos(2 * y) + 0.002 * rng.standard_normal(x.shape)
    V = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    F = np.concatenate([np.stack([a, a + 1, a + n], 1), np.stack([a + 1, a + n + 1, a + n], 1)])
    return V, F.astype(np.int64)


def load_arrays(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a mesh file, through meshmark's own loader."""
    from meshlab_filters.io import load_mesh

    mesh = load_mesh(path)
    return mesh.V, mesh.F


@pytest.fixture(scope="session")
def cow() -> tuple[np.ndarray, np.ndarray]:
    return load_arrays(shared_mesh("cow.obj"))


@pytest.fixture(scope="session")
def grid() -> tuple[np.ndarray, np.ndarray]:
    return grid_mesh()
