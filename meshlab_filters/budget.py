"""``embed --max-mrms``: the strongest watermark whose MRMS stays within a budget.

The mark is prepared once (``meshmark.watermark.prepare_mark``) and applied at each
probed strength; pymeshlab's Hausdorff filter measures the MRMS (``distance``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

import meshmark
from meshlab_filters.distance import strength_for_budget
from meshmark.defaults import STRENGTH_RANGE
from meshmark.usecases import Budget
from meshmark.watermark import PreparedMark, prepare_mark


def mrms_budget(max_mrms: float) -> Budget:
    """The ``budget`` of ``meshmark.usecases.embed_and_save`` for an MRMS limit (% of the
    bounding-box diagonal): returns (strength, achieved MRMS %)."""

    def choose(prepared: PreparedMark) -> tuple[float, float]:
        s, achieved = strength_for_budget(lambda s: prepared.apply(s)[0], prepared.V,
                                          prepared.F, max_mrms, lo=STRENGTH_RANGE[0],
                                          hi=STRENGTH_RANGE[1])
        return float(s), float(achieved)

    return choose


def embed_within_budget(V: np.ndarray, F: np.ndarray, max_mrms: float, *,
                        progress: Any = None, **options: Any
                        ) -> tuple[np.ndarray, meshmark.Key, float]:
    """``meshmark.embed`` at the strongest strength within ``max_mrms`` (% of diagonal).

    Returns (V_w (m, 3), key, achieved MRMS in %).
    """
    prepared = prepare_mark(V, F, progress=progress, **options)
    s, achieved = mrms_budget(max_mrms)(prepared)
    V_w, key = prepared.apply(s)
    return V_w, key, achieved
