"""The strength search shared by every distortion budget (``meshmark.budget``), the numpy
MRMS budget of front ends without pymeshlab, and the heat map's per-vertex colours
(``meshmark.report``: Blender's MRMS budget and heat-map toggle)."""

from __future__ import annotations

import numpy as np
import pytest

import meshmark
from meshmark.budget import search_strength
from meshmark.errors import ParameterError
from meshmark.report import heat_colors, mrms_budget, mrms_percent, vertex_displacement

from .conftest import grid_mesh


def test_search_finds_the_largest_strength_within_the_limit_in_few_steps() -> None:
    calls: list[float] = []

    def measure(s: float) -> float:
        calls.append(s)
        return 3.0 * s ** 1.3

    s, value = search_strength(measure, 0.5, lo=0.0, hi=1.0, tol=0.02)
    assert 0.98 * 0.5 <= value <= 0.5 and value == pytest.approx(measure(s))
    assert len(calls) <= 5
    assert search_strength(lambda s: s, 5.0, hi=1.0) == (1.0, 1.0)  # hi fits
    with pytest.raises(ValueError, match="lowest strength"):
        search_strength(lambda s: 10 * s, 0.01, lo=0.5, hi=1.0)
    with pytest.raises(ValueError):
        search_strength(lambda s: s, -1.0, hi=1.0)


def test_numpy_mrms_budget_holds_the_embed_within_the_limit() -> None:
    V, F = grid_mesh(30)
    prepared = meshmark.prepare_mark(V, F, seed=5, bits=16, band=0.3)
    strength, achieved = mrms_budget(0.01)(prepared)
    V_w, _ = prepared.apply(strength)
    assert mrms_percent(V, V_w, F) == pytest.approx(achieved)
    assert 0.98 * 0.01 <= achieved <= 0.01
    half = mrms_percent(V, prepared.apply(strength / 2)[0], F)
    assert half == pytest.approx(achieved / 2, rel=0.05)  # MRMS is linear in the strength
    with pytest.raises(ParameterError, match="max MRMS"):
        mrms_budget(5.0)


def test_heat_colours_brighten_with_the_displacement_and_ignore_loose_vertices() -> None:
    V, F = grid_mesh(10)
    V = np.vstack([V, [[9.0, 9.0, 9.0]]])  # an unreferenced vertex
    V_w = V.copy()
    V_w[:, 2] += np.linspace(0.0, 1e-3, len(V))
    V_w[-1, 2] += 1.0
    d = vertex_displacement(V, V_w)
    assert d == pytest.approx(np.abs(V_w - V)[:, 2])
    rgba = heat_colors(V, F, d)
    assert rgba.shape == (len(V), 4) and np.all(rgba[:, 3] == 1.0)
    light = rgba[:-1, :3].sum(axis=1)
    assert np.all(np.diff(light) >= -1e-12) and light[-1] > 2.5 > 0.1 > light[0]
    assert rgba[-1, :3].sum() < 0.1  # the loose vertex is dark, and sets no scale
    linear = heat_colors(V, F, d, linear=True)
    assert np.all(linear[:, :3] <= rgba[:, :3] + 1e-12)  # sRGB -> linear darkens
    with pytest.raises(meshmark.MeshmarkError):
        heat_colors(V, F, d[:-1])
