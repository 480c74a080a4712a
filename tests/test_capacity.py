"""Capacity-aware defaults (issue 11 part 4): a small mesh gets a wider band and/or
fewer bits when the caller left them to the defaults, and the key says so."""

from __future__ import annotations

import numpy as np
import pytest

from meshmark import Key, embed
from meshmark.defaults import (
    DEFAULT_BAND,
    DEFAULT_BITS,
    MAX_AUTO_BAND,
    MIN_AUTO_BITS,
    MIN_SLOTS_PER_BIT,
)
from meshmark.errors import PayloadError
from meshmark.schemes import get_scheme
from meshmark.watermark import Capacity, choose_capacity, planned_slots, prepare_mark
from tests.conftest import grid_mesh

SCH = get_scheme("meshmark")


def test_choice_rule_on_patch_sizes():
    big = [500] * 12                     # 600 slots at 0.1: enough for 32 bits
    assert choose_capacity(SCH, big, DEFAULT_BITS, band=None, bits=None,
                           message=False) == Capacity(DEFAULT_BAND, DEFAULT_BITS, 600)
    small = [450, 450]                   # 90 slots at 0.1
    c = choose_capacity(SCH, small, DEFAULT_BITS, band=None, bits=None, message=False)
    assert c.band_widened and c.band == pytest.approx(MAX_AUTO_BAND)
    assert c.slots == planned_slots(SCH, small, MAX_AUTO_BAND)
    assert c.bits_reduced and c.bits == max(MIN_AUTO_BITS, c.slots // MIN_SLOTS_PER_BIT)
    assert "band widened" in c.note() and "bits reduced" in c.note()
    # explicit values are never changed
    c = choose_capacity(SCH, small, 32, band=0.1, bits=32, message=False)
    assert not c.changed and c.band == 0.1 and c.bits == 32
    # a message's code is never shortened: the band only is widened
    c = choose_capacity(SCH, small, 60, band=None, bits=None, message=True)
    assert c.band_widened and not c.bits_reduced and c.bits == 60
    # the full-spectrum baselines' band sizes are known only after solving
    assert choose_capacity(get_scheme("ohbuchi"), small, 32, band=None, bits=None,
                           message=False) is None


def test_small_mesh_defaults_recorded_in_key():
    V, F = grid_mesh(30)                 # 900 vertices: 2 sub-meshes
    prepared = prepare_mark(V, F, seed=4)
    cap = prepared.capacity
    assert cap is not None and cap.changed
    V_w, key = prepared.apply(0.001)
    assert key.bits == cap.bits and key.band == pytest.approx(cap.band)
    assert key.extra["capacity"] == cap.to_dict()
    again = Key.from_json(key.to_json())  # the key parser accepts what was recorded
    assert again.extra["capacity"] == cap.to_dict() and again.bits == cap.bits
    # explicit bits and band: today's behaviour, nothing recorded
    _, key2 = embed(V, F, seed=4, bits=DEFAULT_BITS, band=DEFAULT_BAND, strength=0.001)
    assert key2.bits == DEFAULT_BITS and key2.band == DEFAULT_BAND
    assert "capacity" not in key2.extra


def test_large_enough_mesh_keeps_defaults():
    V, F = grid_mesh(75)                 # 5,625 vertices
    prepared = prepare_mark(V, F, seed=1)
    assert prepared.capacity is not None and not prepared.capacity.changed
    _, key = prepared.apply(0.001)
    assert key.bits == DEFAULT_BITS and key.band == DEFAULT_BAND and not key.extra


def test_message_too_long_for_the_widest_band_is_refused_with_advice():
    V, F = grid_mesh(12)                 # 144 vertices: at most 28 slots
    with pytest.raises(PayloadError, match="larger band"):
        embed(V, F, seed=1, message="a message far too long for a mesh of this size")
    assert np.isfinite(V).all()
