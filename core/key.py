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

from .defaults import BITS_RANGE, SCHEME_NAMES
from .errors import KeyFormatError
from .files import atomic_write
from .formats.common import read_regular_file

KEY_FORMAT = "meshmark-key"
KEY_VERSION = 1

# Keys come from other people (a shared registry, an e-mail): every limit below bounds
# what reading one may cost, whatever it contains.
#: Largest key file read (bytes); the key of a 10^7-vertex mesh is ~15 MB.
MAX_KEY_BYTES = 64 * 2**20
#: Largest vertex count a key's labels may declare (they decompress to 4 bytes each).
MAX_KEY_VERTICES = 2**28
#: Deepest nesting of JSON arrays/objects accepted (a key needs 3).
MAX_KEY_DEPTH = 32
#: Largest tangential gain read from a key: the gain scales a unit-RMS tangent field
#: to the requested relative RMS (≤ TANGENT_RANGE[1]) and exceeds it only where the
#: normals are nearly parallel to the keyed axis.
MAX_KEY_TANGENT_GAIN = 1e6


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
        """The key document; KeyFormatError if a field is not finite (never invalid JSON)."""
        try:
            return json.dumps(self.to_dict(), indent=1, sort_keys=True, allow_nan=False) + "\n"
        except ValueError:
            raise KeyFormatError("the key holds a number that is not finite (the mesh's "
                                 "coordinates or the strength are out of range)") from None

    @classmethod
    def from_json(cls, text: str | bytes) -> Key:
        """Parse and validate a key document; KeyFormatError for anything else.

        Bounded cost: at most ``MAX_KEY_BYTES``, no NaN/Infinity (nor numbers that
        overflow to them), nesting at most ``MAX_KEY_DEPTH`` deep, labels decompressed
        with a cap.
        """
        if len(text) > MAX_KEY_BYTES:
            raise KeyFormatError(f"the key is {len(text):,} bytes, larger than the limit "
                                 f"of {MAX_KEY_BYTES:,}")
        try:
            doc = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
        except RecursionError:
            raise KeyFormatError("the key is not valid JSON (nested too deeply)") from None
        except (ValueError, TypeError) as exc:
            raise KeyFormatError(f"the key is not valid JSON ({exc})") from None
        _check_depth(doc)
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
        if not BITS_RANGE[0] <= bits <= BITS_RANGE[1]:
            raise KeyFormatError(f"key field 'bits' must be in [{BITS_RANGE[0]}, "
                                 f"{BITS_RANGE[1]}], got {bits}")
        wm = _field(doc, "watermark", str)
        if len(wm) != bits or set(wm) - {"0", "1"}:
            raise KeyFormatError("key field 'watermark' must be a string of 'bits' 0/1 digits")
        seed = _field(doc, "seed", int)
        if not 0 <= seed < 2**63:
            raise KeyFormatError("key field 'seed' must be an integer in [0, 2**63)")
        labels = _decode_labels(_field(doc, "labels", dict))
        patches = _field(doc, "patches", int)
        if len(labels) == 0 or labels.min() < -1 or labels.max() + 1 != patches:
            raise KeyFormatError("key field 'labels' does not match field 'patches'")
        checksum = _float_list(doc, "band_checksum")
        if len(checksum) != patches:
            raise KeyFormatError("key field 'band_checksum' must have one value per sub-mesh")
        fingerprint = _check_fingerprint(_field(doc, "fingerprint", dict))
        if fingerprint["vertices"] != len(labels):
            raise KeyFormatError("key fingerprint and labels disagree on the vertex count")
        message = doc.get("message")
        if message is not None and not isinstance(message, str):
            raise KeyFormatError("key field 'message' must be a string or null")
        ecc = _check_ecc(doc.get("ecc"), bits)
        if (message is None) != (ecc is None):
            raise KeyFormatError("key fields 'message' and 'ecc' must be given together")
        adaptive = doc.get("adaptive")
        if adaptive is not None:
            adaptive = np.asarray(_float_list(doc, "adaptive"))
            if len(adaptive) != patches or not np.all(adaptive > 0):
                raise KeyFormatError("key field 'adaptive' must have one positive value per "
                                     "sub-mesh")
        tangent = _positive_float(doc, "tangent", zero=True, default=0.0)
        if tangent > MAX_KEY_TANGENT_GAIN:
            raise KeyFormatError(f"key field 'tangent' must be at most "
                                 f"{MAX_KEY_TANGENT_GAIN:g}, got {tangent!r}")
        if tangent > 0 and scheme != "meshmark":
            raise KeyFormatError("key field 'tangent' is for the 'meshmark' scheme only")
        strength = _positive_float(doc, "strength")
        alpha = _positive_float(doc, "alpha")
        band = _positive_float(doc, "band")
        if band > 1.0:
            raise KeyFormatError(f"key field 'band' must be a fraction in (0, 1], got {band!r}")
        extra = doc.get("extra")
        if extra is None:
            extra = {}
        if not isinstance(extra, dict):
            raise KeyFormatError("key field 'extra' must be an object")
        for name in ("created", "software"):
            if not isinstance(doc.get(name, ""), str):
                raise KeyFormatError(f"key field {name!r} must be a string")
        patch_size = _field(doc, "patch_size", int)
        if patch_size < 8:
            raise KeyFormatError("key field 'patch_size' must be at least 8")
        return cls(
            scheme=scheme,
            seed=seed,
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
            extra=dict(extra),
        )

    # -- files -------------------------------------------------------------------------
    def save(self, path: str | Path, *, force: bool = False) -> Path:
        """Write the key atomically; refuses to overwrite unless ``force``."""
        return atomic_write(path, self.to_json(), force=force)

    @classmethod
    def load(cls, path: str | Path) -> Key:
        """Read and validate a key file (KeyFormatError naming the file otherwise).

        Only a regular file of at most ``MAX_KEY_BYTES`` is read: a FIFO, socket or
        device (also behind a symlink, e.g. to /dev/zero) is refused without opening it.
        """
        path = Path(path)

        def error(p: Path, reason: str) -> KeyFormatError:
            if reason == "file does not exist":
                return KeyFormatError(f"key file {p} does not exist")
            return KeyFormatError(f"cannot read key file {p}: {reason}")

        raw = read_regular_file(path, MAX_KEY_BYTES, error)
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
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
    """(count,) int32 labels; the decompression is capped at the declared count, so a
    zlib bomb costs at most 4 × MAX_KEY_VERTICES bytes."""
    if doc.get("encoding") != "zlib+base64:int32le":
        raise KeyFormatError(f"key labels: unknown encoding {doc.get('encoding')!r}")
    count = doc.get("count")
    if isinstance(count, bool) or not isinstance(count, int) \
            or not 0 < count <= MAX_KEY_VERTICES:
        raise KeyFormatError(f"key labels: 'count' must be an integer in [1, "
                             f"{MAX_KEY_VERTICES}]")
    data = doc.get("data", "")
    if not isinstance(data, str):
        raise KeyFormatError("key labels: the data is not valid base64/zlib")
    want = 4 * count
    try:
        inflater = zlib.decompressobj()
        raw = inflater.decompress(base64.b64decode(data, validate=True), want + 1)
    except (ValueError, zlib.error, TypeError):
        raise KeyFormatError("key labels: the data is not valid base64/zlib") from None
    if len(raw) != want or not inflater.eof:
        raise KeyFormatError("key labels: the decoded count does not match 'count'")
    return np.frombuffer(raw, dtype="<i4").astype(np.int32)


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a valid JSON number")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"number {text[:20]} overflows a float")
    return x


def _check_depth(doc: Any) -> None:
    """KeyFormatError if arrays/objects nest deeper than MAX_KEY_DEPTH (iterative)."""
    stack = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node \
            if isinstance(node, list) else ()
        for child in children:
            if isinstance(child, dict | list):
                if depth + 1 > MAX_KEY_DEPTH:
                    raise KeyFormatError(f"the key nests deeper than {MAX_KEY_DEPTH} levels")
                stack.append((child, depth + 1))


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _check_fingerprint(fp: dict[str, Any]) -> dict[str, Any]:
    for name in ("vertices", "faces", "connectivity", "summary"):
        if name not in fp:
            raise KeyFormatError(f"key field 'fingerprint' lacks {name!r}")
    for name in ("vertices", "faces", "referenced"):
        if name in fp and not _count(fp[name]):
            raise KeyFormatError(f"key fingerprint {name!r} must be an integer >= 0")
    if not isinstance(fp["connectivity"], str):
        raise KeyFormatError("key fingerprint 'connectivity' must be a string")
    summary = fp["summary"]
    if not isinstance(summary, list) or not 0 < len(summary) <= 64 or not all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
        for x in summary
    ):
        raise KeyFormatError("key fingerprint 'summary' must be a list of numbers")
    return fp


def _check_ecc(ecc: Any, bits: int) -> dict[str, Any] | None:
    """The ``ecc`` record of a message key: {"code": str, "bytes": 1..MAX_MESSAGE_BYTES}
    whose coded length is ``bits``; None for a key without a message."""
    if ecc is None:
        return None
    from .payload import CODE_NAME, CONSTRAINT, MAX_MESSAGE_BYTES

    if not isinstance(ecc, dict) or not isinstance(ecc.get("code"), str):
        raise KeyFormatError("key field 'ecc' must be an object with a 'code' string")
    n = ecc.get("bytes")
    if not _count(n) or not 1 <= n <= MAX_MESSAGE_BYTES:
        raise KeyFormatError(f"key field 'ecc.bytes' must be an integer in [1, "
                             f"{MAX_MESSAGE_BYTES}]")
    if ecc["code"] == CODE_NAME and bits != 2 * (8 * (n + 2) + CONSTRAINT - 1):
        raise KeyFormatError("key fields 'ecc.bytes' and 'bits' disagree")
    return ecc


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
