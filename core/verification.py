"""Verification: is a key's watermark in a suspect mesh? (private: needs the original)

align the suspect (registration + remeshing onto the original connectivity) →
[compensate] → project on each band → despread → the verdict: the calibrated
false-alarm probability of the chip-level statistic (SPEC §3), with the paper's bit
correlation, bit errors and 499-mark response beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .alignment.pose import same_faces, undo_pose
from .alignment.registration import register_to
from .alignment.remesh import match_vertices, remesh_onto
from .defaults import (
    DEFAULT_MAX_FALSE_POSITIVE,
    DEFAULT_THRESHOLD,
)
from .detector import chip_statistic, decision_rule, detect, false_alarm_bound
from .errors import KeyMismatchError
from .extraction import despread, sign_units, signs_are_keyed, slot_amplitudes, slot_readings
from .key import Key
from .mesh import (
    MeshInfo,
    validate_mesh,
)
from .params import check_max_false_positive, check_threshold
from .schemes import Scheme, get_scheme, slot_layout
from .spectral import BandBasis, band_checksum
from .watermark import Progress, SpectralFrame, band_stream, check_original, spectral_frame


@dataclass
class VerifyResult:
    """Outcome of ``verify``; ``to_dict()`` gives the JSON of ``meshmark verify --json``.

    present: the verdict, by ``decision_rule``: the calibrated one (false-alarm
    probability ≤ max_false_positive, the default) or the paper's (correlation ≥
    threshold, when ``verify`` was given a threshold).
    statistic: T, the chip-level statistic of the soft slot readings (dimensionless;
    ≤ sqrt(sign_units)); false_alarm_probability: its bound under the null
    (``detector.false_alarm_bound``: min(exp(−T²/2), 3.178 P(η ≥ T)); 1.0 where T ≤ 0, or
    where the key has no keyed signs to bound it by);
    log10_false_alarm: log10 of that bound, finite where the float underflows to 0.0.
    threshold: the paper rule's correlation threshold (``DEFAULT_THRESHOLD`` when none was
    given: reported for the paper's tables, not the rule unless decision_rule says so).
    message_crc_ok: the key carries a message and its decode passed the CRC (None: no
    message in the key).
    """

    present: bool
    correlation: float
    threshold: float
    bits: int
    bit_errors: int
    false_positive_probability: float
    message: str | None
    extracted: np.ndarray
    responses: np.ndarray
    missing_fraction: float
    scheme: str
    registration: dict[str, Any] = field(default_factory=dict)
    statistic: float = 0.0
    false_alarm_probability: float = 1.0
    log10_false_alarm: float = 0.0
    decision_rule: str = ""
    message_crc_ok: bool | None = None
    max_false_positive: float = DEFAULT_MAX_FALSE_POSITIVE
    sign_units: int = 0

    def to_dict(self) -> dict[str, Any]:
        r = self.responses
        return {
            "present": bool(self.present),
            "correlation": float(self.correlation),
            "threshold": float(self.threshold),
            "bits": int(self.bits),
            "bit_errors": int(self.bit_errors),
            "false_positive_probability": float(self.false_positive_probability),
            "message": self.message,
            "message_crc_ok": None if self.message_crc_ok is None else bool(self.message_crc_ok),
            "statistic": float(self.statistic),
            "false_alarm_probability": float(self.false_alarm_probability),
            "log10_false_alarm": float(self.log10_false_alarm),
            "decision_rule": self.decision_rule,
            "max_false_positive": float(self.max_false_positive),
            "sign_units": int(self.sign_units),
            "scheme": self.scheme,
            "missing_fraction": float(self.missing_fraction),
            "response_max": float(r.max()) if len(r) else 0.0,
            "response_count": int(len(r)),
            "extracted": "".join("1" if b > 0 else "0" for b in self.extracted),
            "registration": self.registration,
        }


def verify(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
           F_suspect: np.ndarray, key: Key, *, threshold: float | None = None,
           max_false_positive: float = DEFAULT_MAX_FALSE_POSITIVE,
           progress: Progress | None = None, jobs: int | None = None,
           bases: Sequence[BandBasis] | None = None) -> VerifyResult:
    """Is the key's watermark in the suspect mesh? (private: needs the original).

    The suspect may have any connectivity, pose and scale: it is registered onto the
    original and resampled on the original's vertices first (``align_suspect``).
    Verdict (SPEC §3): present ⇔ the false-alarm bound of the chip-level statistic is
    ≤ ``max_false_positive`` (in (0, 1); default 1e-6). An explicit ``threshold`` selects
    the paper's protocol instead: present ⇔ bit correlation ≥ threshold.
    jobs: threads for the original's eigen-solves (None = all cores; same result for
    every value). Verify holds every band basis (about 8·band·patch_size bytes per
    vertex): the extraction reads each one more than once.
    bases: the original's band bases from an earlier solve (``meshmark.bases_cache``),
    used when they fit the key (same verdict, bit for bit), else solved afresh.
    """
    max_fp = check_max_false_positive(max_false_positive)
    if threshold is not None:
        threshold = check_threshold(threshold)
    V0, F0 = validate_mesh(V_original, F_original)
    Vs, Fs = validate_mesh(V_suspect, F_suspect)
    info = MeshInfo(V0, F0)  # the original's edges, normals, ... computed once
    check_original(V0, F0, key, info=info)
    sch = get_scheme(key.scheme)
    frame = original_frame(V0, F0, key, sch, info=info, bases=bases, jobs=jobs,
                           progress=progress)
    V_hat, missing, reg_info, resampled = align_suspect(V0, F0, V_suspect=Vs, F_suspect=Fs,
                                                        info=info)
    # normal-ray remeshing places vertices on the original's normal lines: nothing
    # tangential survives it, so the tangential channel is read only with a correspondence
    readings = slot_readings(sch, key, V0, F0, V_hat, missing, frame,
                             tangential=resampled is None, resampled=resampled)
    layout = slot_layout(sch, [b.B.shape[1] for b in frame.bases], key.bits, key.seed)
    soft = despread(readings, layout, key.bits)
    det = detect(np.where(soft >= 0, 1, -1), key.watermark,
                 threshold=DEFAULT_THRESHOLD if threshold is None else threshold,
                 seed=key.seed)
    signs, amps = sign_units(sch, layout, key.watermark, slot_amplitudes(readings))
    T = chip_statistic(signs, amps)
    bounded = signs_are_keyed(sch, key)
    p_fa, log10_fa = false_alarm_bound(T) if bounded else (1.0, 0.0)
    rule = decision_rule(max_fp, threshold)
    if threshold is None and not bounded:
        # the paper scheme has no chips, and a message's bits are a code word: nothing in
        # the key is random, so no false-alarm bound exists; keep the paper's rule
        rule = (decision_rule(None, DEFAULT_THRESHOLD) + f" (scheme {sch.name!r} with a "
                "message: no keyed signs, no false-alarm bound)")
        present = det.present
    elif threshold is None:
        present = log10_fa <= np.log10(max_fp)  # in log space: P may underflow to 0.0
    else:
        present = det.present
    message, crc_ok = None, None
    if key.message is not None and key.ecc is not None:
        from .payload import decode_message

        # decode_message returns None exactly when the CRC (or the UTF-8) check fails
        message = decode_message(soft, key.ecc)
        crc_ok = message is not None
    used = info.referenced
    return VerifyResult(
        present=bool(present), correlation=det.correlation, threshold=det.threshold,
        bits=key.bits, bit_errors=det.bit_errors,
        false_positive_probability=det.false_positive_probability, message=message,
        extracted=det.extracted, responses=det.responses,
        missing_fraction=float(missing[used].mean()) if used.any() else 0.0,
        scheme=sch.name, registration=reg_info, statistic=T,
        false_alarm_probability=p_fa, log10_false_alarm=log10_fa, decision_rule=rule,
        message_crc_ok=crc_ok, max_false_positive=max_fp, sign_units=int(len(signs)),
    )


def original_frame(V0: np.ndarray, F0: np.ndarray, key: Key, sch: Scheme, *,
                   info: MeshInfo, bases: Sequence[BandBasis] | None = None,
                   jobs: int | None = None, progress: Progress | None = None
                   ) -> SpectralFrame:
    """The original's frame with every band basis, checked against the key's checksums.

    bases: cached bases; taken when there is one per sub-mesh, of its size, and every
    band checksum recomputed from them and V0 equals the key's — then no eigen-solve
    runs. Otherwise (no cache, or a stale or damaged one) the bases are solved. Raises
    KeyMismatchError when the solved bases disagree with the key.
    """
    if bases is not None:
        frame = band_stream(V0, F0, key.labels, sch, key.band, info=info)
        if len(bases) == len(frame.vertices) and all(
                b.B.ndim == 2 and b.B.shape[0] == len(v)
                for b, v in zip(bases, frame.vertices, strict=True)):
            frame.checksums = np.array([band_checksum(b, V0[v]) for b, v
                                        in zip(bases, frame.vertices, strict=True)])
            if not (np.abs(frame.checksums - key.band_checksum) > 1e-6).any():
                frame.bases, frame.edges = list(bases), []
                return frame
    frame = spectral_frame(V0, F0, key.labels, sch, key.band, progress, jobs=jobs, info=info)
    bad = np.flatnonzero(np.abs(frame.checksums - key.band_checksum) > 1e-6)
    if len(bad):
        raise KeyMismatchError(
            f"the spectral basis of {len(bad)} of {len(frame.bases)} sub-meshes differs from "
            f"the key's (first: sub-mesh {int(bad[0])}): wrong original, or a numerical "
            "library that disagrees with the one used at embedding"
        )
    return frame


def align_suspect(V0: np.ndarray, F0: np.ndarray, *, V_suspect: np.ndarray,
                  F_suspect: np.ndarray, info: MeshInfo | None = None
                  ) -> tuple[np.ndarray, np.ndarray, dict[str, Any],
                             tuple[np.ndarray, np.ndarray] | None]:
    """Bring the suspect onto the original's vertices.

    Returns (V_hat (m, 3), missing (m,), info, resampled): same connectivity (only
    positions attacked): the vertex correspondence is known, so the pose is undone in
    closed form and V_hat is the suspect's own vertices. Otherwise register (ICP with
    scale, affine for anisotropic), then recover the correspondence of a copy made of
    the original's own faces (re-ordered, cropped, also after smoothing:
    ``match_vertices``), else remesh by normal ray casting. resampled: in that last
    case the registered suspect (V (n, 3), F (u, 3)), which ``slot_readings`` also
    reads at its own vertices; else None (every vertex of the suspect is in V_hat).
    """
    Vs, Fs = V_suspect, F_suspect
    info = MeshInfo(V0, F0) if info is None else info
    if same_faces(F0, F_suspect=Fs, n_original=len(V0), n_suspect=len(Vs)):
        V_hat, pose = undo_pose(V0, info.referenced, V_suspect=Vs)
        return V_hat, np.zeros(len(V0), dtype=bool), pose, None
    reg = register_to(V0, F0, V_suspect=Vs, F_suspect=Fs)
    fit = {"rms": float(reg.rms), "scale": float(reg.scale)}
    matched = match_vertices(V0, F0, V_suspect=reg.V, F_suspect=Fs)
    if matched is not None:
        return matched[0], matched[1], {"method": "icp+matching", **fit}, None
    V_hat, missing = remesh_onto(V0, F0, V_suspect=reg.V, F_suspect=Fs,
                                 normals=info.vertex_normals)
    return V_hat, missing, {"method": "icp+remesh", **fit}, (reg.V, Fs)


