"""The evidence of a verification, in numbers and words: what verify saw, the record.

``soft_readings`` recomputes, for the report, what ``meshmark.verify`` saw — the aligned
suspect, the per-bit soft readings and the pose — through the very functions verify
calls (``align_suspect``, ``extract_soft``), since ``VerifyResult`` keeps only the hard
bits. ``explain`` turns a result into the sentences a non-expert reads;
``key_parameters`` lists the key's public parameters (never its seed or labels).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..files import file_sha256
from ..mesh import bbox_diagonal, referenced_mask

__all__ = ["explain", "file_sha256", "fmt", "key_parameters", "soft_readings"]

def _rotation_angle(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def soft_readings(V_original: np.ndarray, F_original: np.ndarray, V_suspect: np.ndarray,
                  F_suspect: np.ndarray, key: Any) -> dict[str, Any]:
    """What verify saw, for the report.

    Returns {"soft": (k,) soft bit readings (units of α; sign = the hard bit),
    "V_registered": (n, 3) the suspect's vertices in the original's frame, "F_registered":
    (u, 3) its faces (the pair to picture), "V_aligned": (m, 3) the suspect resampled on
    the original's vertices (what was read), "missing": (m,) bool vertices of the
    original not found in the suspect, "registration": {method, scale, rotation_deg,
    rotation (3×3 list), translation, rms, rms_percent}}.
    """
    from ..alignment.pose import umeyama
    from ..extraction import extract_soft
    from ..mesh import validate_mesh as _vm
    from ..schemes import get_scheme
    from ..verification import align_suspect
    from ..watermark import spectral_frame

    V0, F0 = _vm(V_original, F_original)
    Vs, Fs = _vm(V_suspect, F_suspect)
    sch = get_scheme(key.scheme)
    frame = spectral_frame(V0, F0, key.labels, sch, key.band)
    V_hat, missing, info, resampled = align_suspect(V0, F0, V_suspect=Vs, F_suspect=Fs)
    soft = extract_soft(sch, key, V0, F0, V_hat, missing, frame,
                        tangential=resampled is None, resampled=resampled)
    used = referenced_mask(F0, len(V0))
    if info.get("method") == "correspondence":
        s, R, t = umeyama(V0[used], Vs[used])   # suspect ≈ s R x + t
        V_reg = V_hat                           # same connectivity: the suspect itself
    else:
        from ..alignment.registration import register_to

        # deterministic: the registration verify ran
        reg = register_to(V0, F0, V_suspect=Vs, F_suspect=Fs)
        s, R, t = reg.scale, reg.rotation, reg.translation
        # the suspect's own vertices and faces in the original's frame: V_hat fills the
        # missing (cropped) vertices with placeholders and would picture what is not there
        V_reg = reg.V
    diag = bbox_diagonal(V0, used)
    rms = float(info.get("rms", np.sqrt(((V_hat[used & ~missing] - V0[used & ~missing]) ** 2)
                                        .sum(axis=1).mean())))
    reg_info = {**{k: v for k, v in info.items() if isinstance(v, str | int | float)},
                "scale": float(s), "rotation_deg": _rotation_angle(np.asarray(R)),
                "rotation": np.asarray(R).round(6).tolist(),
                "translation": np.asarray(t, dtype=float).round(9).tolist(),
                "rms": rms, "rms_percent": 100.0 * rms / diag if diag > 0 else 0.0}
    return {"soft": np.asarray(soft, dtype=np.float64), "V_registered": V_reg,
            "F_registered": Fs, "V_aligned": V_hat, "missing": missing,
            "registration": reg_info}



def _one_in(p: float) -> str:
    if p <= 0:
        return "less than 1 in 10³⁰⁸"
    n = 1.0 / p
    for size, word in ((1e12, "trillion"), (1e9, "billion"), (1e6, "million")):
        if n >= size and n < 1e15:
            return f"about 1 in {n / size:.3g} {word}"
    if n >= 1e15:
        return f"about 1 in 10^{math.log10(n):.0f}"
    return f"about 1 in {n:,.0f}" if n >= 10 else f"{100 * p:.3g} %"


def explain(result: dict[str, Any]) -> dict[str, str]:
    present = bool(result.get("present"))
    p = result.get("false_alarm_probability", result.get("false_positive_probability"))
    rule = result.get("decision_rule")
    if present:
        verdict = "The watermark of this key IS present in the suspect mesh."
    else:
        verdict = "The watermark of this key was NOT found in the suspect mesh."
    words = ""
    if p is not None:
        p = float(p)
        words = (f"If the suspect had never been marked with this key, a reading at least "
                 f"this strong would occur by pure chance with probability {p:.3g} "
                 f"({_one_in(p)}). ")
        if present:
            words += ("That chance is so small that the reading is evidence the key's "
                      "watermark is in the suspect.")
        else:
            words += ("That is not small enough to be evidence: unmarked meshes produce "
                      "such readings too.")
    if rule:
        words += f" Decision rule: {rule}."
    return {"verdict": verdict, "probability": words}


def fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {fmt(x)}" for k, x in v.items())
    return str(v)



def key_parameters(key: Any) -> dict[str, Any]:
    """The key's public parameters for the record (never the seed or the labels)."""
    params: dict[str, Any] = {"scheme": key.scheme, "bits": key.bits,
                              "strength (fraction of the diagonal)": key.strength,
                              "alpha (mesh units)": key.alpha, "patch size": key.patch_size,
                              "band": key.band, "sub-meshes": key.n_patches,
                              "tangent gain": key.tangent,
                              "adaptive strength": key.adaptive is not None,
                              "message payload": key.message is not None,
                              "key created": key.created, "key software": key.software}
    if isinstance(key.extra.get("welded"), dict):
        w = key.extra["welded"]
        params["welded"] = f"{w.get('vertices')} → {w.get('welded_vertices')} vertices"
    return params
