"""Range checks of every option a caller can give, in one place.

Each ``check_*`` returns the value converted to its type or raises
:class:`~meshmark.errors.ParameterError` with a message that names the valid range. The
library calls them at its entry points (``prepare_mark``, ``PreparedMark.apply``,
``detect``), so the command line, the pymeshlab filters and Blender all refuse the same
values with the same words; the command line also uses them as argparse types, so a
bad option fails before any file is read. The ranges are constants of
``meshmark.defaults``.
"""

from __future__ import annotations

import math
import operator
from typing import Any

from .defaults import (
    BITS_RANGE,
    MAX_MRMS_RANGE,
    PATCH_SIZE_RANGE,
    STRENGTH_RANGE,
    TANGENT_RANGE,
    THRESHOLD_RANGE,
)
from .errors import ParameterError

__all__ = [
    "check_band",
    "check_bits",
    "check_max_mrms",
    "check_message",
    "check_patch_size",
    "check_seed",
    "check_strength",
    "check_tangent",
    "check_threshold",
]

#: Seeds are stored in the key as JSON integers and fed to 64-bit hashes.
SEED_LIMIT = 2**63


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be a finite number, got {value!r}")
    return x


def _integer(value: Any, name: str, lo: int, hi: int) -> int:
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    if isinstance(value, int):
        n = value
    else:
        x = _number(value, name)
        if x != int(x):
            raise ParameterError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
        n = int(x)
    if not lo <= n <= hi:
        raise ParameterError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return n


def check_bits(bits: Any) -> int:
    """Watermark length k, an integer in ``BITS_RANGE``."""
    return _integer(bits, "bits", *BITS_RANGE)


def check_patch_size(patch_size: Any) -> int:
    """Vertices per sub-mesh, an integer in ``PATCH_SIZE_RANGE``."""
    return _integer(patch_size, "patch size", *PATCH_SIZE_RANGE)


def check_seed(seed: Any) -> int:
    """A secret seed, an integer (Python or numpy) in [0, 2**63); returned as int."""
    try:
        n = operator.index(seed) if not isinstance(seed, bool) else None
    except TypeError:
        n = None
    if n is None or not 0 <= n < SEED_LIMIT:
        raise ParameterError(f"seed must be an integer in [0, 2**63), got {seed!r}")
    return int(n)


def check_strength(strength: Any) -> float:
    """Relative strength (fraction of the bounding-box diagonal) in ``STRENGTH_RANGE``."""
    lo, hi = STRENGTH_RANGE
    s = _number(strength, "strength")
    if not lo <= s <= hi:
        raise ParameterError(f"strength must be in [{lo:g}, {hi:g}] (a fraction of the "
                             f"bounding-box diagonal), got {strength!r}")
    return s


def check_tangent(tangent: Any) -> float:
    """The meshmark scheme's relative tangential RMS, in ``TANGENT_RANGE``."""
    lo, hi = TANGENT_RANGE
    t = _number(tangent, "tangent")
    if not lo <= t <= hi:
        raise ParameterError(f"tangent must be in [{lo:g}, {hi:g}], got {tangent!r}")
    return t


def check_band(band: Any) -> float:
    """Fraction of each sub-mesh's spectrum carrying the mark, in (0, 1]."""
    b = _number(band, "band")
    if not 0.0 < b <= 1.0:
        raise ParameterError(f"band must be a fraction in (0, 1], got {band!r}")
    return b


def check_threshold(threshold: Any) -> float:
    """Detector threshold on the bit correlation, in (0, 1] (``THRESHOLD_RANGE``)."""
    lo, hi = THRESHOLD_RANGE
    t = _number(threshold, "threshold")
    if not lo < t <= hi:
        raise ParameterError(f"threshold must be in ({lo:g}, {hi:g}], got {threshold!r}")
    return t


def check_max_false_positive(value: Any) -> float:
    """The calibrated verdict's limit on the false-alarm probability, in (0, 1)."""
    p = _number(value, "max_false_positive (a probability in (0, 1))")
    if not 0.0 < p < 1.0:
        raise ParameterError(f"max_false_positive must be in (0, 1), got {value!r}")
    return p


def check_max_mrms(max_mrms: Any) -> float:
    """An MRMS budget in % of the bounding-box diagonal, in ``MAX_MRMS_RANGE``."""
    lo, hi = MAX_MRMS_RANGE
    x = _number(max_mrms, "max MRMS")
    if not lo <= x <= hi:
        raise ParameterError(f"max MRMS must be in [{lo:g}, {hi:g}] (% of the bounding-box "
                             f"diagonal), got {max_mrms!r}")
    return x


def check_message(message: Any) -> str:
    """A text payload: a str that encodes to at most ``MAX_MESSAGE_BYTES`` UTF-8 bytes.

    Command-line arguments that are not valid UTF-8 arrive as lone surrogates
    (``surrogateescape``); they are refused here rather than failing at encoding.
    """
    from .payload import MAX_MESSAGE_BYTES

    if not isinstance(message, str):
        raise ParameterError(f"message must be text, got {type(message).__name__}")
    try:
        n = len(message.encode("utf-8"))
    except UnicodeEncodeError:
        raise ParameterError("message must be valid UTF-8 text (it contains bytes that "
                             "are not UTF-8)") from None
    if n == 0 or n > MAX_MESSAGE_BYTES:
        raise ParameterError(f"message must be 1 to {MAX_MESSAGE_BYTES} bytes of UTF-8 text, "
                             f"got {n} bytes")
    return message
