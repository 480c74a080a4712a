"""meshmark: robust, invisible ownership watermarks for 3D triangle meshes.

Arrays in, arrays out: ``V`` (m, 3) float64 vertex positions, ``F`` (t, 3) int64
triangles. The two entry points are ``embed`` and ``verify``; the key is ``Key``.
"""

__version__ = "0.1.0"

from .errors import (  # noqa: E402
    KeyFormatError,
    KeyMismatchError,
    MeshError,
    MeshmarkError,
    PayloadError,
)
from .key import Key  # noqa: E402
from .watermark import (  # noqa: E402
    DEFAULT_BAND,
    DEFAULT_BITS,
    DEFAULT_PATCH_SIZE,
    DEFAULT_SCHEME,
    DEFAULT_STRENGTH,
    DEFAULT_TANGENT,
    VerifyResult,
    embed,
    verify,
)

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
    "VerifyResult",
    "__version__",
    "embed",
    "verify",
]
