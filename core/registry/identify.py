"""Identification of a suspect's original in the registry (paper §3.2's initial search).

Two stages: the descriptor ranks every entry (vectorised, < 0.1 s for 1,000 entries),
then :func:`rerank` re-orders the few nearest candidates — those within
:data:`RERANK_RATIO` times the best descriptor distance, at most :data:`RERANK_CANDIDATES`
— by the residual of a rigid registration of the suspect onto each candidate's stored
original (:func:`meshmark.registry.descriptors.alignment_residual`). The descriptor cannot
tell apart two entries of the same surface at another scale or resolution (``igea.ply``
and ``venus-original.off`` of the shared meshes are one scan, the latter ×10 and
decimated), nor a model from a similar-looking one after a strong attack; the
registration can.

Files are never read here: the front end passes its mesh reader as ``load``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import MeshmarkError
from ..key import Key
from .descriptors import (
    DESCRIPTOR_VERSION,
    N_ROWS,
    alignment_residual,
    entry_distance,
    shape_descriptor,
)
from .store import Match, Registry, RegistryError

RERANK_RATIO = 1.6
"""Candidates within this factor of the best descriptor distance are re-ranked (measured:
the true original was within 1.56× of the best on every descriptor miss, seeds 1–4)."""

RESIDUAL_FIT = 0.1
"""Residual below which a registration counts as a fit (measured: true originals ≤ 0.03
after every SPEC §4 attack, wrong candidates ≥ 0.2); a failed registration says nothing."""

RERANK_CANDIDATES = 4
"""At most this many candidates are registered against the suspect."""

MeshLoader = Callable[[Path], tuple[np.ndarray, np.ndarray]]
"""Loads a stored original: path -> (V (m,3) float64, F (t,3) int64)."""


def json_float(x: float | None) -> float | None:
    """x for JSON output: ``None`` for ``None`` and non-finite values (JSON has no inf)."""
    return None if x is None or not np.isfinite(x) else float(x)


@dataclass(frozen=True)
class Attempt:
    """One candidate tried by :func:`identify_and_verify`."""

    match: Match
    result: Any  # meshmark.VerifyResult | None
    error: str | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe summary: entry id/name, descriptor distance, verdict or error."""
        doc: dict[str, Any] = {"id": self.match.entry.id, "name": self.match.entry.name,
                               "distance": self.match.distance,
                               "residual": json_float(self.match.residual)}
        if self.result is not None:
            doc.update(present=bool(self.result.present),
                       correlation=float(self.result.correlation))
        if self.error is not None:
            doc["error"] = self.error
        return doc


def mesh_descriptor(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """The registry's descriptor of a mesh (V (m,3), F (t,3)) -> (D,) float32.

    Wraps :func:`meshmark.registry.descriptors.shape_descriptor` and turns its ``ValueError``
    (no usable faces, NaN coordinates) into a :class:`~meshmark.errors.MeshmarkError`.
    """
    try:
        return shape_descriptor(V, F)
    except MeshmarkError as exc:
        raise MeshmarkError(f"cannot describe the mesh: {exc}") from exc


def registry_distance(query: np.ndarray, database: np.ndarray) -> np.ndarray:
    """Metric for :meth:`Registry.identify`: query (D,), database (N, N_ROWS·D) flat blobs."""
    return entry_distance(query, np.asarray(database).reshape(len(database), N_ROWS, -1))


def rerank(V_s: np.ndarray, F_s: np.ndarray, matches: Sequence[Match], *,
           load: MeshLoader, ratio: float = RERANK_RATIO,
           limit: int = RERANK_CANDIDATES) -> list[Match]:
    """Second identification stage: re-order the nearest candidates by registration residual.

    V_s (n,3), F_s (u,3): the suspect; ``matches``: descriptor ranking, closest first.
    The leading candidates with ``distance <= ratio * best`` (at most ``limit``) get
    their stored original loaded (``load``, the front end's mesh reader) and the
    :func:`~meshmark.registry.descriptors.alignment_residual` of the suspect against it; they are
    re-ordered so that those that fit (residual < :data:`RESIDUAL_FIT`) come first, by
    residual, then the others in descriptor order (a registration that failed, a missing
    or unreadable original — residual ``inf`` — says nothing about the candidate), all
    with ``residual`` set, followed by the other matches unchanged. With fewer than two
    such candidates, ``matches`` is returned as is.
    """
    if not matches:
        return []
    best = matches[0].distance
    n_close = sum(1 for m in matches[:limit] if m.distance <= ratio * best)
    if n_close < 2:
        return list(matches)
    scored = []
    for m in matches[:n_close]:
        residual = float("inf")
        if m.entry.object_path.is_file():
            try:
                V_o, F_o = load(m.entry.object_path)
                residual = alignment_residual(V_o, F_o, V_suspect=V_s, F_suspect=F_s)
            except MeshmarkError:
                pass
        scored.append(replace(m, residual=residual))
    fits = sorted((m for m in scored if m.residual < RESIDUAL_FIT), key=lambda m: m.residual)
    scored = fits + [m for m in scored if not m.residual < RESIDUAL_FIT]
    return scored + list(matches[n_close:])


def identify_mesh(V: np.ndarray, F: np.ndarray, reg: Registry, *, top: int = 5,
                  rerank_candidates: bool = True, load: MeshLoader
                  ) -> list[Match]:
    """The ``top`` entries of an open registry closest to the suspect (V (n,3), F (u,3)).

    Descriptor ranking, then (unless ``rerank_candidates`` is false) :func:`rerank`.
    """
    desc = mesh_descriptor(V, F)
    want = max(top, RERANK_CANDIDATES) if rerank_candidates else top
    matches = reg.identify(desc, descriptor_version=DESCRIPTOR_VERSION,
                           distance=registry_distance, top=want)
    if rerank_candidates:
        matches = rerank(V, F, matches, load=load)
    return matches[:top]


def verify_candidates(V_s: np.ndarray, F_s: np.ndarray, reg: Registry, *, load: MeshLoader,
                      verify: Callable[..., Any], top: int = 5
                      ) -> tuple[Match | None, Any, list[Attempt]]:
    """Verify the suspect (V_s (n,3), F_s (u,3)) against its nearest entries, in order.

    ``verify(V_original, F_original, V_suspect, F_suspect, key)`` is ``meshmark.verify``
    with the caller's options bound. Stops at the first candidate that reads present.
    Returns ``(match, result, attempts)``; ``match`` and ``result`` are ``None`` when no
    candidate read present. A candidate whose key does not fit (e.g. a mismatch error)
    is recorded in ``attempts`` and skipped. Raises :class:`RegistryError` when the
    registry is empty.
    """
    attempts: list[Attempt] = []
    matches = identify_mesh(V_s, F_s, reg, top=top, load=load)
    if not matches:
        raise RegistryError(f"registry {reg.root} has no entries")
    for match in matches:
        try:
            key = Key.from_json(reg.key_json(match.entry.id))
            if not match.entry.object_path.is_file():
                raise RegistryError(f"stored original is missing: {match.entry.object_path}")
            V_o, F_o = load(match.entry.object_path)
            result = verify(V_o, F_o, V_s, F_s, key)
        except MeshmarkError as exc:
            attempts.append(Attempt(match, None, str(exc)))
            continue
        attempts.append(Attempt(match, result, None))
        if result.present:
            return match, result, attempts
    return None, None, attempts
