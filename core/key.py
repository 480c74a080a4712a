"""The secret key: one versioned JSON document, validated field by field on load.

The key holds everything extraction needs besides the original mesh: the scheme and
its parameters, the watermark seed and bits, the METIS labels (extraction never
re-partitions), a fingerprint of the original and the per-sub-mesh band checksums.
A SHA-256 digest over the canonical JSON of all other fields detects corruption and
hand edits.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .defaults import SCHEME_NAMES
from .errors import KeyFormatError
from .files import atomic_write

KEY_FORMAT = "meshmark-key"
KEY_VERSION = 1


@dataclass
class Key:
    """Everything needed to verify a watermark, besides the original mesh.

    labels: (m,) int32 sub-mesh of each vertex (-1 = unreferenced).
    watermark: (k,) int8 of ±1.
    band_checksum: (P,) float per sub-mesh, see ``meshmark.spectral.band_checksum``.
    alpha: absolute strength (mesh units) = strength × bbox diagonal.
    tangent: gain of the ``meshmark`` scheme's tangential displacement along
    ``meshmark.watermark.tangent_field`` (0 = purely normal; keys written before it
    existed read as 0).
    """

    scheme: str
    seed: int
    watermark: np.ndarray
    strength: float
    alpha: float
    patch_size: int
    band: float
    labels: np.ndarray
    fingerprint: dict[str, Any]
    band_checksum: np.ndarray
    message: str | None = None
    ecc: dict[str, Any] | None = None
    adaptive: np.ndarray | None = None
    tangent: float = 0.0
    created: str = ""
    software: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def bits(self) -> int:
        return int(len(self.watermark))

    @property
    def n_vertices(self) -> int:
        return int(len(self.labels))

    @property
    def n_patches(self) -> int:
        return int(self.labels.max()) + 1 if len(self.labels) else 0

    # -- serialisation ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        body: dict[str, Any] = {
            "format": KEY_FORMAT,
            "version": KEY_VERSION,
            "scheme": self.scheme,
            "seed": int(self.seed),
            "bits": self.bits,
            "watermark": "".join("1" if b > 0 else "0" for b in self.watermark),
            "message": self.message,
            "ecc": self.ecc,
            "strength": float(self.strength),
            "alpha": float(self.alpha),
            "patch_size": int(self.patch_size),
            "band": float(self.band),
            "patches": self.n_patches,
            "labels": _encode_labels(self.labels),
            "fingerprint": self.fingerprint,
            "band_checksum": [round(float(x), 12) for x in self.band_checksum],
            "adaptive": None if self.adaptive is None
            else [round(float(x), 12) for x in self.adaptive],
            "tangent": float(self.tangent),
            "created": self.created,
            "software": self.software,
            "extra": self.extra,
        }
        body["digest"] = _digest(body)
        return body

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n"

    @classmethod
    def from_json(cls, text: str) -> Key:
        try:
            doc = json.loads(text)
        except (ValueError, TypeError) as exc:
            raise KeyFormatError(f"the key is not valid JSON ({exc})") from None
        return cls.from_dict(doc)

    @classmethod
    def from_dict(cls, doc: Any) -> Key:
        if not isinstance(doc, dict):
            raise KeyFormatError("the key must be a JSON object")
        if doc.get("format") != KEY_FORMAT:
            raise KeyFormatError(f"not a meshmark key (field 'format' is {doc.get('format')!r})")
        version = doc.get("version")
        if version != KEY_VERSION:
            raise KeyFormatError(
                f"key version {version!r} is not supported (this meshmark reads {KEY_VERSION})"
            )
        digest = doc.get("digest")
        body = {k: v for k, v in doc.items() if k != "digest"}
        if not isinstance(digest, str) or digest != _digest(body):
            raise KeyFormatError("the key's digest does not match its contents "
                                 "(the key is corrupt or was edited by hand)")
        scheme = _field(doc, "scheme", str)
        if scheme not in SCHEME_NAMES:
            raise KeyFormatError(f"key field 'scheme' must be one of {SCHEME_NAMES}, "
                                 f"got {scheme!r}")
        bits = _field(doc, "bits", int)
        wm = _field(doc, "watermark", str)
        if bits < 1 or len(wm) != bits or set(wm) - {"0", "1"}:
            raise KeyFormatError("key field 'watermark' must be a string of 'bits' 0/1 digits")
        labels = _decode_labels(_field(doc, "labels", dict))
        patches = _field(doc, "patches", int)
        if len(labels) == 0 or labels.min() < -1 or labels.max() + 1 != patches:
            raise KeyFormatError("key field 'labels' does not match field 'patches'")
        checksum = _float_list(doc, "band_checksum")
        if len(checksum) != patches:
            raise KeyFormatError("key field 'band_checksum' must have one value per sub-mesh")
        fingerprint = _field(doc, "fingerprint", dict)
        for name in ("vertices", "faces", "connectivity", "summary"):
            if name not in fingerprint:
                raise KeyFormatError(f"key field 'fingerprint' lacks {name!r}")
        if fingerprint["vertices"] != len(labels):
            raise KeyFormatError("key fingerprint and labels disagree on the vertex count")
        message = doc.get("message")
        if message is not None and not isinstance(message, str):
            raise KeyFormatError("key field 'message' must be a string or null")
        ecc = doc.get("ecc")
        if ecc is not None and not isinstance(ecc, dict):
            raise KeyFormatError("key field 'ecc' must be an object or null")
        adaptive = doc.get("adaptive")
        if adaptive is not None:
            adaptive = np.asarray(_float_list(doc, "adaptive"))
            if len(adaptive) != patches:
                raise KeyFormatError("key field 'adaptive' must have one value per sub-mesh")
        tangent = _positive_float(doc, "tangent", zero=True, default=0.0)
        if tangent > 0 and scheme != "meshmark":
            raise KeyFormatError("key field 'tangent' is for the 'meshmark' scheme only")
        strength = _positive_float(doc, "strength")
        alpha = _positive_float(doc, "alpha")
        band = _positive_float(doc, "band")
        patch_size = _field(doc, "patch_size", int)
        if patch_size < 8:
            raise KeyFormatError("key field 'patch_size' must be at least 8")
        return cls(
            scheme=scheme,
            seed=_field(doc, "seed", int),
            watermark=np.array([1 if c == "1" else -1 for c in wm], dtype=np.int8),
            strength=strength,
            alpha=alpha,
            patch_size=patch_size,
            band=band,
            labels=labels,
            fingerprint=fingerprint,
            band_checksum=np.asarray(checksum, dtype=np.float64),
            message=message,
            ecc=ecc,
            adaptive=adaptive,
            tangent=float(tangent),
            created=str(doc.get("created", "")),
            software=str(doc.get("software", "")),
            extra=dict(doc.get("extra") or {}),
        )

    # -- files -------------------------------------------------------------------------
    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write the key atomically; refuses to overwrite unless ``force``."""
        return atomic_write(path, self.to_json(), force=force)

    @classmethod
    def load(cls, path: str | Path) -> Key:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise KeyFormatError(f"key file {path} does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise KeyFormatError(f"cannot read key file {path}: {exc}") from None
        if not text.strip():
            raise KeyFormatError(f"key file {path} is empty")
        try:
            return cls.from_json(text)
        except KeyFormatError as exc:
            raise KeyFormatError(f"{path}: {exc}") from None


def _digest(body: dict[str, Any]) -> str:
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _encode_labels(labels: np.ndarray) -> dict[str, Any]:
    raw = np.ascontiguousarray(labels, dtype="<i4").tobytes()
    return {
        "encoding": "zlib+base64:int32le",
        "count": int(len(labels)),
        "data": base64.b64encode(zlib.compress(raw, 9)).decode("ascii"),
    }


def _decode_labels(doc: dict[str, Any]) -> np.ndarray:
    if doc.get("encoding") != "zlib+base64:int32le":
        raise KeyFormatError(f"key labels: unknown encoding {doc.get('encoding')!r}")
    count = doc.get("count")
    try:
        raw = zlib.decompress(base64.b64decode(doc.get("data", ""), validate=True))
    except (ValueError, zlib.error, TypeError):
        raise KeyFormatError("key labels: the data is not valid base64/zlib") from None
    labels = np.frombuffer(raw, dtype="<i4").astype(np.int32)
    if not isinstance(count, int) or len(labels) != count:
        raise KeyFormatError("key labels: the decoded count does not match 'count'")
    return labels


def _field(doc: dict[str, Any], name: str, kind: type) -> Any:
    if name not in doc:
        raise KeyFormatError(f"key field {name!r} is missing")
    value = doc[name]
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise KeyFormatError(f"key field {name!r} must be an integer, got {value!r}")
    if kind is not int and not isinstance(value, kind):
        raise KeyFormatError(f"key field {name!r} must be of type {kind.__name__}")
    return value


def _positive_float(doc: dict[str, Any], name: str, *, zero: bool = False,
                    default: float | None = None) -> float:
    """A finite number > 0 (≥ 0 with ``zero``); ``default`` when the field is absent."""
    if default is not None and name not in doc:
        return default
    value = doc.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or (value < 0 if zero else value <= 0):
        kind = "a number >= 0" if zero else "a positive number"
        raise KeyFormatError(f"key field {name!r} must be {kind}, got {value!r}")
    return float(value)


def _float_list(doc: dict[str, Any], name: str) -> list[float]:
    value = doc.get(name)
    if not isinstance(value, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value
    ):
        raise KeyFormatError(f"key field {name!r} must be a list of numbers")
    return [float(x) for x in value]
