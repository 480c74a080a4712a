"""meshmark: robust, invisible ownership watermarks for 3D triangle meshes.

Arrays in, arrays out: ``V`` (m, 3) float64 vertex positions, ``F`` (t, 3) int64
triangles. The two entry points are ``embed`` and ``verify``; the key is ``Key``. Sub-packages:
``formats`` (mesh files), ``files`` (atomic writes), ``usecases`` (embed with files, all
or nothing), ``alignment``, and — not part of the library the Blender extension vendors —
``evaluation`` (attacks, metrics) and ``registry`` (the owner registry).
"""

from .defaults import (
    DEFAULT_BAND,
    DEFAULT_BITS,
    DEFAULT_PATCH_SIZE,
    DEFAULT_SCHEME,
    DEFAULT_STRENGTH,
    DEFAULT_TANGENT,
)
from .errors import (
    KeyFormatError,
    KeyMismatchError,
    MeshError,
    MeshmarkError,
    PayloadError,
)
from .key import Key
from .version import __version__
from .watermark import PreparedMark, VerifyResult, embed, prepare_mark, verify

__all__ = [
    "DEFAULT_BAND",
    "DEFAULT_BITS",
    "DEFAULT_PATCH_SIZE",
    "DEFAULT_SCHEME",
    "DEFAULT_STRENGTH",
    "DEFAULT_TANGENT",
    "Key",
    "KeyFormatError",
    "KeyMismatchError",
    "MeshError",
    "MeshmarkError",
    "PayloadError",
    "PreparedMark",
    "VerifyResult",
    "__version__",
    "embed",
    "prepare_mark",
    "verify",
]
