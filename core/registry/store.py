"""Owner registry: originals, their keys and their shape descriptors (paper §3.2).

Verification is private (it needs the original and its key), so an owner with many
models keeps them here and lets :meth:`Registry.identify` find which original a suspect
copy came from. Stdlib ``sqlite3`` + numpy only; meshes are never parsed here (the
caller passes the descriptor, computed by :mod:`meshmark.registry.descriptors`).

Layout of a registry directory::

    <dir>/registry.sqlite3         the database (WAL mode)
    <dir>/objects/<sha256>.<ext>   the original files, content-addressed (byte copies)
    <dir>/bases/<sha256>-<key sha256>.npz
                                   the original's band bases for that key, written at
                                   registration so that verify skips its eigen-solves
                                   (:mod:`meshmark.bases_cache`; a cache only: it may
                                   be missing or deleted at any time)

Concurrency and crash safety:

* Every connection sets a busy timeout and WAL journaling, and every write runs inside
  ``BEGIN IMMEDIATE`` (one writer at a time; readers are never blocked).
* :meth:`Registry.add` copies the original to a unique temporary name in ``objects/``
  (outside the lock, since copying is the slow part), fsyncs it, then — inside the write
  transaction — renames it to its content address and inserts the row. A crash before
  the commit leaves at most an unreferenced object file, never a row without its file:
  a half-written entry is never visible.
* :meth:`Registry.remove` moves an object that no other row references to a trash name
  inside the write transaction, and deletes it after the commit (moving it back if the
  commit fails), so a concurrent ``add`` of the same content cannot lose its file.

Opening (``Registry(root, mode=...)``, see :mod:`meshmark.registry.database`):
``mode="create"`` (``register``) creates the registry if there is none; ``"write"``
(``remove``) and ``"read"`` (``list``, ``identify``, ``verify --registry``) refuse a
folder without one ("no registry at PATH") and create nothing; a ``"read"`` registry
never writes. Whose file it is is decided before any write; every open runs SQLite's
``quick_check``, and so does a statement that fails with an ``sqlite3.DatabaseError``.
Rows are validated as they are read: a damaged row (a count that is not an integer, a
content address that is not a SHA-256 — which could otherwise name a path outside
``objects/``) is a :class:`RegistryError` naming the entry; ``remove`` still deletes it.

A database file that is not an SQLite database, is damaged, or is some other program's
database raises :class:`RegistryError` (a :class:`~meshmark.errors.MeshmarkError`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sqlite3
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import FileSet
from .database import (
    MODES,
    RegistryError,
    corrupt,
    damage,
    inspect_database,
    open_database,
    write,
)

DB_NAME = "registry.sqlite3"
OBJECTS = "objects"
BASES = "bases"
SQLITE_MAX_INT = 2**63 - 1

# A content address: a file's SHA-256, or "none-<token>" for descriptor-only rows. Checked
# on every read because the address becomes a path under objects/.
_ADDRESS = re.compile(r"[0-9a-f]{64}|none-[0-9a-f]{32}")
_EXT = re.compile(r"(\.[0-9a-z]{1,16})?")


def _damaged_row(entry_id: object, column: str, value: object) -> RegistryError:
    text = repr(value)
    text = text if len(text) <= 40 else text[:37] + "..."
    return RegistryError(f"registry entry {entry_id!r} is damaged ({column} = {text}); "
                         f"'meshmark remove {entry_id!r}' deletes it")


@dataclass(frozen=True)
class Entry:
    """One registered original. ``object_path`` is the content-addressed copy's path."""

    id: int
    name: str
    sha256: str
    ext: str
    n_vertices: int
    n_faces: int
    created: str
    descriptor_version: int
    object_path: Path

    def to_dict(self) -> dict:
        """JSON-safe dict (paths as strings)."""
        return {
            "id": self.id,
            "name": self.name,
            "sha256": self.sha256,
            "ext": self.ext,
            "n_vertices": self.n_vertices,
            "n_faces": self.n_faces,
            "created": self.created,
            "descriptor_version": self.descriptor_version,
            "object_path": str(self.object_path),
        }


@dataclass(frozen=True)
class Match:
    """One identification candidate: the entry and its descriptor distance (smaller = closer).

    ``residual`` is the second-stage alignment residual
    (:func:`meshmark.registry.descriptors.alignment_residual`) when the candidate was re-ranked,
    else ``None``.
    """

    entry: Entry
    distance: float
    residual: float | None = None


@dataclass(frozen=True)
class Registration:
    """What :meth:`Registry.register` did.

    ``existing``: the same original file (SHA-256) was already registered with the same
    key (same key digest), and ``entry`` is that entry — nothing was added.
    ``same_original``: ids of the other entries of the same original file, registered
    with other keys (per-customer copies: allowed, but worth saying).
    """

    entry: Entry
    existing: bool
    same_original: tuple[int, ...] = ()


def default_registry_dir() -> Path:
    """``$MESHMARK_REGISTRY`` if set, else the per-user data directory + ``meshmark/registry``.

    Linux/BSD: ``$XDG_DATA_HOME`` or ``~/.local/share``; macOS: ``~/Library/Application
    Support``; Windows: ``%LOCALAPPDATA%`` (or ``~/AppData/Local``).
    """
    env = os.environ.get("MESHMARK_REGISTRY")
    if env:
        return Path(env).expanduser()
    home = Path.home()
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = home / "Library" / "Application Support"
    else:
        base = Path(os.environ.get("XDG_DATA_HOME") or home / ".local" / "share")
    return base / "meshmark" / "registry"


def descriptor_to_blob(descriptor: np.ndarray) -> bytes:
    """(D,) float descriptor -> little-endian float32 bytes (4·D bytes)."""
    return np.ascontiguousarray(descriptor, dtype="<f4").tobytes()


def blob_to_descriptor(blob: bytes) -> np.ndarray:
    """Inverse of :func:`descriptor_to_blob` -> (D,) float32."""
    return np.frombuffer(blob, dtype="<f4")


class Registry:
    """An owner registry at ``root``. Use as a context manager or call :meth:`close`.
    Every method opens no extra connection; one per instance.

    ``mode``: ``"create"`` (the default: create the registry if there is none),
    ``"write"`` (it must exist) or ``"read"`` (it must exist; nothing is ever written).
    """

    def __init__(self, root: str | os.PathLike | None = None, *, mode: str = "create"):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {mode!r}")
        self.root = Path(root).expanduser() if root is not None else default_registry_dir()
        self.db_path = self.root / DB_NAME
        self.objects = self.root / OBJECTS
        self.mode = mode
        state = inspect_database(self.db_path)
        if state != "ours" and mode != "create":
            detail = "" if state == "missing" else f" ({self.db_path} is an empty database)"
            raise RegistryError(f"no registry at {self.root}{detail}")
        if mode == "create":
            try:
                self.objects.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise RegistryError(
                    f"cannot create registry directory {self.root}: {exc}") from exc
        self._con = open_database(self.db_path, mode=mode, fresh=state != "ours")

    def _failed(self, exc: sqlite3.DatabaseError) -> RegistryError:
        """The error for a failed statement: damage if quick_check finds any."""
        con = getattr(self, "_con", None)
        error = damage(con, self.db_path) if con is not None else None
        return error or corrupt(self.db_path, exc)

    def _query(self, sql: str, params: tuple = ()) -> list[tuple]:
        try:
            return self._con.execute(sql, params).fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._failed(exc) from exc

    def close(self) -> None:
        """Close the database connection (idempotent)."""
        if self._con is not None:
            self._con.close()
            self._con = None  # type: ignore[assignment]

    def __enter__(self) -> Registry:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- entries ------------------------------------------------------------------------
    _COLUMNS = "id, name, sha256, ext, n_vertices, n_faces, created, descriptor_version"

    def _entry(self, row: tuple) -> Entry:
        """An :class:`Entry` from a row, every column checked (a damaged row raises)."""
        id_, name, sha, ext, nv, nf, created, dver = row
        checks = (
            ("id", id_, type(id_) is int),
            ("name", name, isinstance(name, str)),
            ("sha256", sha, isinstance(sha, str) and _ADDRESS.fullmatch(sha) is not None),
            ("ext", ext, isinstance(ext, str) and _EXT.fullmatch(ext) is not None),
            ("n_vertices", nv, type(nv) is int and nv >= 0),
            ("n_faces", nf, type(nf) is int and nf >= 0),
            ("created", created, isinstance(created, str)),
            ("descriptor_version", dver, type(dver) is int),
        )
        for column, value, ok in checks:
            if not ok:
                raise _damaged_row(id_, column, value)
        return Entry(
            id=id_, name=name, sha256=sha, ext=ext, n_vertices=nv, n_faces=nf,
            created=created, descriptor_version=dver, object_path=self.objects / f"{sha}{ext}",
        )

    @staticmethod
    def _id(entry_id: int) -> int | None:
        """``entry_id`` as an int SQLite can bind, or ``None`` (no such entry can exist)."""
        try:
            value = int(entry_id)
        except (TypeError, ValueError, OverflowError):
            return None
        return value if -SQLITE_MAX_INT - 1 <= value <= SQLITE_MAX_INT else None

    def add(
        self,
        original: str | os.PathLike,
        key_json: str,
        descriptor: np.ndarray,
        *,
        descriptor_version: int,
        n_vertices: int,
        n_faces: int,
        name: str | None = None,
    ) -> Entry:
        """Register an original file with its key text and descriptor; returns the entry.

        :meth:`register` without its report (the same original with the same key again
        returns the existing entry).
        """
        return self.register(original, key_json, descriptor,
                             descriptor_version=descriptor_version, n_vertices=n_vertices,
                             n_faces=n_faces, name=name).entry

    def register(
        self,
        original: str | os.PathLike,
        key_json: str,
        descriptor: np.ndarray,
        *,
        descriptor_version: int,
        n_vertices: int,
        n_faces: int,
        name: str | None = None,
    ) -> Registration:
        """Register an original file with its key text and descriptor.

        ``original``: path of the mesh file (copied byte for byte into ``objects/``).
        ``key_json``: the key document (must parse as a JSON object). ``descriptor``:
        (D,) float vector. The same file (SHA-256) with the same key — the same key text,
        or the same ``digest`` field — is not added again: the existing entry is returned
        with ``existing=True``. The same file with another key is added, and the other
        entries of that file are listed in ``same_original``. Raises
        :class:`RegistryError` on bad input.
        """
        if self.mode == "read":
            raise RegistryError("this registry was opened read-only")
        src = Path(original)
        if not src.is_file():
            raise RegistryError(f"original {src} is not a readable file")
        try:
            doc = json.loads(key_json)
            if not isinstance(doc, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            raise RegistryError(f"key is not a JSON key document: {exc}") from exc
        digest = doc.get("digest") if isinstance(doc.get("digest"), str) else None
        desc = np.asarray(descriptor, dtype=np.float32).ravel()
        if desc.size == 0 or not np.all(np.isfinite(desc)):
            raise RegistryError("descriptor is empty or not finite")
        ext = src.suffix.lower()
        if _EXT.fullmatch(ext) is None:
            raise RegistryError(f"original {src}: the file extension {ext!r} is not supported")
        key_sha = hashlib.sha256(key_json.encode("utf-8")).hexdigest()
        tmp = self.objects / f".tmp-{uuid.uuid4().hex}{ext}"
        h = hashlib.sha256()
        try:
            with open(src, "rb") as fin, open(tmp, "xb") as fout:
                for block in iter(lambda: fin.read(1 << 20), b""):
                    h.update(block)
                    fout.write(block)
                fout.flush()
                os.fsync(fout.fileno())
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise RegistryError(f"cannot copy {src} into the registry: {exc}") from exc
        sha = h.hexdigest()
        final = self.objects / f"{sha}{ext}"
        created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        try:
            with write(self._con) as con:
                rows = con.execute(
                    f"SELECT {self._COLUMNS}, key_sha256, key_json FROM entries "
                    "WHERE sha256 = ? ORDER BY id", (sha,)).fetchall()
                same = [r for r in rows if r[8] == key_sha or (
                    digest is not None and _key_digest(r[9]) == digest)]
                others = tuple(int(r[0]) for r in rows if r not in same)
                if same:
                    if not final.exists():  # the object was lost: restore it
                        os.replace(tmp, final)
                    return Registration(self._entry(same[0][:8]), True, others)
                os.replace(tmp, final)
                cur = con.execute(
                    "INSERT INTO entries (name, sha256, ext, key_json, key_sha256, descriptor,"
                    " descriptor_version, n_vertices, n_faces, created)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (name or src.name, sha, ext, key_json, key_sha, descriptor_to_blob(desc),
                     int(descriptor_version), int(n_vertices), int(n_faces), created),
                )
                new_id = cur.lastrowid
            return Registration(self.get(int(new_id)), False, others)
        except sqlite3.DatabaseError as exc:
            raise self._failed(exc) from exc
        finally:
            tmp.unlink(missing_ok=True)

    def add_descriptors(
        self, rows: list[tuple[str, np.ndarray]], *, descriptor_version: int
    ) -> list[int]:
        """Insert descriptor-only rows ``(name, descriptor)`` in one transaction.

        For benchmarks and bulk imports of synthetic entries: no object file, an empty
        key ``{}``; their ``object_path`` does not exist. Returns the new ids.
        """
        if self.mode == "read":
            raise RegistryError("this registry was opened read-only")
        created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        ids = []
        try:
            with write(self._con) as con:
                for name, desc in rows:
                    token = uuid.uuid4().hex
                    cur = con.execute(
                        "INSERT INTO entries (name, sha256, ext, key_json, key_sha256, descriptor,"
                        " descriptor_version, n_vertices, n_faces, created)"
                        " VALUES (?, ?, '', '{}', ?, ?, ?, 0, 0, ?)",
                        (name, f"none-{token}", token, descriptor_to_blob(desc),
                         int(descriptor_version), created),
                    )
                    ids.append(int(cur.lastrowid))
        except sqlite3.DatabaseError as exc:
            raise self._failed(exc) from exc
        return ids

    def _column(self, entry_id: int, column: str) -> object:
        value = self._id(entry_id)
        rows = [] if value is None else self._query(
            f"SELECT {column} FROM entries WHERE id = ?", (value,))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        return rows[0][0]

    def get(self, entry_id: int) -> Entry:
        """The entry with this id; :class:`RegistryError` if there is none (or it is damaged)."""
        value = self._id(entry_id)
        rows = [] if value is None else self._query(
            f"SELECT {self._COLUMNS} FROM entries WHERE id = ?", (value,))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        return self._entry(rows[0])

    def bases_path(self, entry_id: int) -> tuple[Path, str]:
        """(path of the entry's cached band bases, its key's SHA-256); the file may not exist.

        Named by the original's and the key's SHA-256 (unique per entry), in ``bases/``.
        """
        sha, key_sha = self._column(entry_id, "sha256"), self._column(entry_id, "key_sha256")
        for column, value in (("sha256", sha), ("key_sha256", key_sha)):
            if not isinstance(value, str) or _ADDRESS.fullmatch(value) is None:
                raise _damaged_row(entry_id, column, value)
        return self.root / BASES / f"{sha}-{key_sha}.npz", str(key_sha)

    def store_bases(self, entry_id: int, writer: Callable[[Path], None]) -> Path:
        """Write the entry's bases cache atomically with ``writer(temporary path)``.

        A crash leaves no half-written cache (``meshmark.files.FileSet``); an existing
        cache is replaced.
        """
        if self.mode == "read":
            raise RegistryError("this registry was opened read-only")
        path, _ = self.bases_path(entry_id)
        try:
            path.parent.mkdir(exist_ok=True)
        except OSError as exc:
            raise RegistryError(f"cannot create {path.parent}: {exc}") from exc
        with FileSet(force=True) as files:
            files.add(path, writer)
            files.commit()
        return path

    def key_json(self, entry_id: int) -> str:
        """The stored key document (JSON text) of an entry."""
        text = self._column(entry_id, "key_json")
        if not isinstance(text, str):
            raise _damaged_row(entry_id, "key_json", text)
        return text

    def descriptor(self, entry_id: int) -> np.ndarray:
        """The stored (D,) float32 descriptor of an entry."""
        blob = self._column(entry_id, "descriptor")
        if not isinstance(blob, bytes) or len(blob) % 4:
            raise _damaged_row(entry_id, "descriptor", blob)
        return blob_to_descriptor(blob)

    def list(self) -> list[Entry]:
        """All entries, oldest first (the first damaged row raises :class:`RegistryError`)."""
        return [self._entry(r) for r in self._query(
            f"SELECT {self._COLUMNS} FROM entries ORDER BY id")]

    def __len__(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM entries")[0][0])

    def remove(self, entry_id: int) -> Entry | None:
        """Delete an entry (and its object file when no other entry uses it); returns it.

        A damaged row (see :meth:`get`) is deleted too, but its object file is left alone —
        its address cannot be trusted to name a file of ours — and ``None`` is returned.
        """
        if self.mode == "read":
            raise RegistryError("this registry was opened read-only")
        value = self._id(entry_id)
        rows = [] if value is None else self._query(
            f"SELECT {self._COLUMNS} FROM entries WHERE id = ?", (value,))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        try:
            entry: Entry | None = self._entry(rows[0])
        except RegistryError:
            entry = None
        try:
            bases: Path | None = self.bases_path(value)[0] if entry is not None else None
        except RegistryError:
            bases = None
        trash: Path | None = None
        try:
            with write(self._con) as con:
                con.execute("DELETE FROM entries WHERE id = ?", (value,))
                if entry is not None:
                    others = con.execute(
                        "SELECT COUNT(*) FROM entries WHERE sha256 = ?", (entry.sha256,)
                    ).fetchone()[0]
                    if others == 0 and entry.object_path.exists():
                        trash = self.objects / f".trash-{uuid.uuid4().hex}"
                        os.replace(entry.object_path, trash)
        except BaseException as exc:
            if entry is not None and trash is not None and trash.exists():
                os.replace(trash, entry.object_path)
            if isinstance(exc, sqlite3.DatabaseError):
                raise self._failed(exc) from exc
            raise
        if trash is not None:
            trash.unlink(missing_ok=True)
        if bases is not None:  # a cache of this entry only (named by its key too)
            bases.unlink(missing_ok=True)
        return entry

    # -- identification -----------------------------------------------------------------
    def all_descriptors(self, descriptor_version: int) -> tuple[np.ndarray, np.ndarray]:
        """All stored descriptors of one version, with one query.

        Returns ``(ids (N,) int64, descriptors (N, D) float32)``. Every descriptor of one
        version has one length; a row whose descriptor is not a blob of the common length
        is damaged (:class:`RegistryError`), never silently left out.
        """
        rows = self._query(
            "SELECT id, descriptor FROM entries WHERE descriptor_version = ? ORDER BY id",
            (int(descriptor_version),),
        )
        if not rows:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.float32)
        sizes = [len(r[1]) if isinstance(r[1], bytes) else -1 for r in rows]
        size = max(set(sizes), key=sizes.count)
        for (id_, blob), n in zip(rows, sizes, strict=True):
            if n != size or n <= 0 or n % 4 or type(id_) is not int:
                raise _damaged_row(id_, "descriptor", blob)
        ids = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
        blob = b"".join(r[1] for r in rows)
        return ids, np.frombuffer(blob, dtype="<f4").reshape(len(rows), size // 4)

    def ranking(
        self, descriptor: np.ndarray, *, descriptor_version: int, distance
    ) -> tuple[np.ndarray, np.ndarray]:
        """Every entry of one descriptor version by distance to a suspect's descriptor.

        ``distance(query, database (N, L)) -> (N,)`` is the descriptor metric over the
        stored flat float32 blobs (e.g. :func:`meshmark.registry.descriptors.entry_distance`
        after a reshape to (N, R, D)). One query loads every descriptor; the comparison is
        vectorised. Returns ``(ids (N,) int64, distances (N,) float64)``, closest first,
        ties in registration order; a NaN distance counts as infinite. Errors of the
        metric (a shape mismatch) become :class:`RegistryError`.
        """
        ids, db = self.all_descriptors(descriptor_version)
        if len(ids) == 0:
            return ids, np.zeros(0, dtype=np.float64)
        q = np.asarray(descriptor, dtype=np.float32)
        try:
            d = np.asarray(distance(q, db), dtype=np.float64)
        except ValueError as exc:
            raise RegistryError(f"registry descriptors do not fit the suspect's: {exc}") from exc
        d = np.where(np.isnan(d), np.inf, d)  # a NaN blob must not sort as a match
        order = np.argsort(d, kind="stable")
        return ids[order], d[order]

    def identify(
        self, descriptor: np.ndarray, *, descriptor_version: int, distance, top: int = 5
    ) -> list[Match]:
        """The ``top`` entries closest to a suspect's descriptor, closest first
        (:meth:`ranking`, with the entries)."""
        ids, d = self.ranking(descriptor, descriptor_version=descriptor_version,
                              distance=distance)
        n = max(0, int(top))
        return [Match(self.get(int(i)), float(x)) for i, x in zip(ids[:n], d[:n], strict=True)]

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` result ('ok' when healthy)."""
        return str(self._query("PRAGMA integrity_check")[0][0])


def _key_digest(key_json: object) -> str | None:
    """The ``digest`` field of a stored key document, ``None`` if it has none."""
    try:
        doc = json.loads(key_json) if isinstance(key_json, str) else None
    except ValueError:
        return None
    digest = doc.get("digest") if isinstance(doc, dict) else None
    return digest if isinstance(digest, str) else None
