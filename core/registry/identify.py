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

:func:`verify_candidates` then verifies every *candidate* — each entry within
:data:`RERANK_RATIO` of the best descriptor distance, and at least the nearest
:data:`MIN_CANDIDATES` — in that order, up to a limit (``max_candidates``, default
:data:`MAX_CANDIDATES`); candidates left untried are counted, never dropped silently.
Per-customer copies (one original registered with several keys) have the same
descriptor, so all of them are candidates together.

Files are never read here: the front end passes its mesh reader as ``load``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..bases_cache import read_bases
from ..errors import MeshmarkError
from ..key import Key
from .descriptors import (
    DESCRIPTOR_VERSION,
    N_ROWS,
    alignment_residual,
    entry_distance,
    shape_descriptor,
)
from .store import Match, Registry

RERANK_RATIO = 1.6
"""Candidates within this factor of the best descriptor distance are re-ranked (measured:
the true original was within 1.56× of the best on every descriptor miss, seeds 1–4)."""

RESIDUAL_FIT = 0.1
"""Residual below which a registration counts as a fit (measured: true originals ≤ 0.03
after every SPEC §4 attack, wrong candidates ≥ 0.2); a failed registration says nothing."""

RERANK_CANDIDATES = 4
"""At most this many distinct originals (file SHA-256) are registered against the suspect."""

MIN_CANDIDATES = 5
"""``verify --registry`` tries at least the nearest this many entries, however far: it
tried exactly these before, and a descriptor miss can leave the true original outside
:data:`RERANK_RATIO` of the best."""

MAX_CANDIDATES = 25
"""Default limit on the candidates ``verify --registry`` verifies (each costs a verify,
about a second for a 3k-vertex original): room for a few per-customer copies of each of
several similar originals. Candidates beyond it are reported as untried."""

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
                               "distance": json_float(self.match.distance),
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
    The leading candidates with ``distance <= ratio * best`` (of at most ``limit``
    distinct originals: entries of one file — per-customer copies — share one
    registration) get their stored original loaded (``load``, the front end's mesh
    reader) and the :func:`~meshmark.registry.descriptors.alignment_residual` of the
    suspect against it; they are re-ordered so that those that fit (residual <
    :data:`RESIDUAL_FIT`) come first, by residual, then the others in descriptor order (a
    registration that failed, a missing or unreadable original — residual ``inf`` — says
    nothing about the candidate), all with ``residual`` set, followed by the other
    matches unchanged. With fewer than two such distinct originals, ``matches`` is
    returned as is.
    """
    if not matches:
        return []
    best = matches[0].distance
    originals: list[str] = []
    n_close = 0
    for m in matches:
        if not m.distance <= ratio * best:
            break
        if m.entry.sha256 not in originals:
            if len(originals) == limit:
                break
            originals.append(m.entry.sha256)
        n_close += 1
    if len(originals) < 2:
        return list(matches)
    residuals: dict[str, float] = {}
    scored = []
    for m in matches[:n_close]:
        if m.entry.sha256 not in residuals:
            residual = float("inf")
            if m.entry.object_path.is_file():
                try:
                    V_o, F_o = load(m.entry.object_path)
                    residual = alignment_residual(V_o, F_o, V_suspect=V_s, F_suspect=F_s)
                except MeshmarkError:
                    pass
            residuals[m.entry.sha256] = residual
        scored.append(replace(m, residual=residuals[m.entry.sha256]))
    fits = sorted((m for m in scored if m.residual < RESIDUAL_FIT), key=lambda m: m.residual)
    scored = fits + [m for m in scored if not m.residual < RESIDUAL_FIT]
    return scored + list(matches[n_close:])


def identify_mesh(V: np.ndarray, F: np.ndarray, reg: Registry, *, top: int = 5,
                  rerank_candidates: bool = True, load: MeshLoader
                  ) -> list[Match]:
    """The ``top`` entries of an open registry closest to the suspect (V (n,3), F (u,3)).

    Descriptor ranking, then (unless ``rerank_candidates`` is false) :func:`rerank` over
    every entry within its ratio — not only the first ``top``, which per-customer copies
    of one original (equal distances) could fill.
    """
    ids, d = reg.ranking(mesh_descriptor(V, F), descriptor_version=DESCRIPTOR_VERSION,
                         distance=registry_distance)
    n = top
    if rerank_candidates and len(ids):
        n = max(top, RERANK_CANDIDATES, int(np.count_nonzero(d <= RERANK_RATIO * d[0])))
    matches = [Match(reg.get(int(i)), float(x)) for i, x in zip(ids[:n], d[:n], strict=True)]
    if rerank_candidates:
        matches = rerank(V, F, matches, load=load)
    return matches[:top]


@dataclass(frozen=True)
class Outcome:
    """What :func:`verify_candidates` found.

    ``match``/``result``: the first candidate whose watermark reads present and its
    ``VerifyResult`` (``None`` when none did). ``attempts``: every candidate tried, in
    order. ``candidates``: how many entries qualified; ``untried``: how many of them were
    not tried because of ``max_candidates`` (0 when a match ended the search);
    ``entries``: the entries compared.
    """

    match: Match | None
    result: Any
    attempts: list[Attempt] = field(default_factory=list)
    candidates: int = 0
    untried: int = 0
    entries: int = 0
    max_candidates: int = MAX_CANDIDATES

    @property
    def matched(self) -> bool:
        return self.match is not None

    @property
    def reason(self) -> str | None:
        """Why no registered original matches (``None`` when one does)."""
        if self.matched:
            return None
        if self.entries == 0:
            return "the registry has no entries"
        failed = sum(1 for a in self.attempts if a.result is None)
        text = (f"the watermark reads absent with every candidate tried "
                f"({len(self.attempts) - failed} of {self.candidates} candidates")
        if failed:
            text += f"; {failed} more could not be verified"
        text += ")"
        if self.untried:
            text += (f"; {self.untried} candidate(s) left untried "
                     f"(limit {self.max_candidates})")
        return text

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: ``matched``, ``reason``, ``original`` (entry dict or ``None``),
        ``tried`` (the attempts), ``candidates``, ``untried``, ``max_candidates``."""
        return {"matched": self.matched, "reason": self.reason,
                "original": self.match.entry.to_dict() if self.match else None,
                "tried": [a.to_dict() for a in self.attempts],
                "candidates": self.candidates, "untried": self.untried,
                "max_candidates": self.max_candidates}


def candidate_count(distances: np.ndarray) -> int:
    """How many of the ranked entries (descriptor distances (N,), ascending) are
    candidates: every one within :data:`RERANK_RATIO` of the best, at least the nearest
    :data:`MIN_CANDIDATES`. Also used by front ends that rank on one machine and verify on
    another (``meshmark batch scan``)."""
    d = np.asarray(distances, dtype=np.float64)
    if len(d) == 0:
        return 0
    return max(min(MIN_CANDIDATES, len(d)), int(np.count_nonzero(d <= RERANK_RATIO * d[0])))


def candidates(V_s: np.ndarray, F_s: np.ndarray, reg: Registry, *, load: MeshLoader
               ) -> tuple[list[Match], int]:
    """The entries worth verifying the suspect (V_s (n,3), F_s (u,3)) against, in order.

    Every entry within :data:`RERANK_RATIO` of the best descriptor distance, and at least
    the nearest :data:`MIN_CANDIDATES`, re-ranked (:func:`rerank`). Returns
    ``(candidates, number of entries compared)``.
    """
    ids, d = reg.ranking(mesh_descriptor(V_s, F_s), descriptor_version=DESCRIPTOR_VERSION,
                         distance=registry_distance)
    if len(ids) == 0:
        return [], 0
    n = candidate_count(d)
    matches = [Match(reg.get(int(i)), float(x)) for i, x in zip(ids[:n], d[:n], strict=True)]
    return rerank(V_s, F_s, matches, load=load), len(ids)


def _cached_bases(reg: Any, match: Match) -> list | None:
    """The entry's cached band bases, or None (none stored, or a registry view without)."""
    if not hasattr(reg, "bases_path"):  # e.g. a batch worker's shipped candidates
        return None
    path, key_sha = reg.bases_path(match.entry.id)
    return read_bases(path, key_digest=key_sha)


def verify_candidates(V_s: np.ndarray, F_s: np.ndarray, reg: Registry, *, load: MeshLoader,
                      verify: Callable[..., Any], max_candidates: int = MAX_CANDIDATES
                      ) -> Outcome:
    """Verify the suspect (V_s (n,3), F_s (u,3)) against its :func:`candidates`, in order.

    ``verify(V_original, F_original, V_suspect, F_suspect, key, bases=...)`` is
    ``meshmark.verify`` with the caller's options bound; ``bases`` is the entry's cached
    band bases when the registry has them (``Registry.bases_path``), else None. Stops at
    the first candidate that reads present, or after ``max_candidates`` (>= 1) attempts.
    A candidate whose key does not fit (e.g. a mismatch error) or whose stored original
    is missing is recorded in the attempts and skipped. Raises
    :class:`~meshmark.errors.MeshmarkError` when candidates were tried and not one of
    them could be verified (an "absent" would then be a guess).
    """
    if max_candidates < 1:
        raise ValueError("max_candidates must be at least 1")
    found, entries = candidates(V_s, F_s, reg, load=load)
    attempts: list[Attempt] = []
    originals: dict[Path, tuple[np.ndarray, np.ndarray]] = {}  # per-customer copies share one
    for match in found[:max_candidates]:
        try:
            key = Key.from_json(reg.key_json(match.entry.id))
            path = match.entry.object_path
            if path not in originals:
                if not path.is_file():
                    raise MeshmarkError(f"stored original is missing: {path}")
                originals[path] = load(path)
            result = verify(*originals[path], V_s, F_s, key, bases=_cached_bases(reg, match))
        except MeshmarkError as exc:
            attempts.append(Attempt(match, None, str(exc)))
            continue
        attempts.append(Attempt(match, result, None))
        if result.present:
            return Outcome(match, result, attempts, len(found), 0, entries, max_candidates)
    if attempts and all(a.result is None for a in attempts):
        errors = "; ".join(f"id {a.match.entry.id} ({a.match.entry.name}): {a.error}"
                           for a in attempts[:3])
        more = f" (and {len(attempts) - 3} more)" if len(attempts) > 3 else ""
        raise MeshmarkError(f"none of the {len(attempts)} candidate(s) could be verified: "
                            f"{errors}{more}")
    return Outcome(None, None, attempts, len(found), len(found) - len(attempts), entries,
                   max_candidates)
