"""Owner registry: originals, their keys and their shape descriptors (paper §3.2).

Verification is private (it needs the original and its key), so an owner with many
models keeps them here and lets :meth:`Registry.identify` find which original a suspect
copy came from. Stdlib ``sqlite3`` + numpy only; meshes are never parsed here (the
caller passes the descriptor, computed by :mod:`meshmark.registry.descriptors`).

Layout of a registry directory::

    <dir>/registry.sqlite3         the database (WAL mode)
    <dir>/objects/<sha256>.<ext>   the original files, content-addressed (byte copies)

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

A database file that is not an SQLite database, is damaged, or is some other program's
database raises :class:`RegistryError` (a :class:`~meshmark.errors.MeshmarkError`).
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshmarkError

DB_NAME = "registry.sqlite3"
OBJECTS = "objects"
SCHEMA_VERSION = 1
APPLICATION_ID = 0x4D4D5247  # "MMRG": marks the file as a meshmark registry
BUSY_TIMEOUT_S = 30.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS entries (
    id                 INTEGER PRIMARY KEY AUTOINCREMENT,
    name               TEXT    NOT NULL,
    sha256             TEXT    NOT NULL,
    ext                TEXT    NOT NULL,
    key_json           TEXT    NOT NULL,
    key_sha256         TEXT    NOT NULL,
    descriptor         BLOB    NOT NULL,
    descriptor_version INTEGER NOT NULL,
    n_vertices         INTEGER NOT NULL,
    n_faces            INTEGER NOT NULL,
    created            TEXT    NOT NULL,
    UNIQUE (sha256, key_sha256)
);
CREATE INDEX IF NOT EXISTS entries_sha ON entries (sha256);
"""


class RegistryError(MeshmarkError):
    """The registry cannot be used: corrupt database, unknown entry, bad key text, ..."""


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


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def descriptor_to_blob(descriptor: np.ndarray) -> bytes:
    """(D,) float descriptor -> little-endian float32 bytes (4·D bytes)."""
    return np.ascontiguousarray(descriptor, dtype="<f4").tobytes()


def blob_to_descriptor(blob: bytes) -> np.ndarray:
    """Inverse of :func:`descriptor_to_blob` -> (D,) float32."""
    return np.frombuffer(blob, dtype="<f4")


class Registry:
    """An owner registry at ``root`` (created on first use). Use as a context manager or
    call :meth:`close`. Every method opens no extra connection; one per instance."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root).expanduser() if root is not None else default_registry_dir()
        self.db_path = self.root / DB_NAME
        self.objects = self.root / OBJECTS
        try:
            self.objects.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RegistryError(f"cannot create registry directory {self.root}: {exc}") from exc
        self._con = self._connect()

    # -- connection ---------------------------------------------------------------------
    def _corrupt(self, exc: Exception) -> RegistryError:
        return RegistryError(
            f"registry database {self.db_path} is corrupt or not a meshmark registry ({exc})"
        )

    def _connect(self) -> sqlite3.Connection:
        try:
            con = sqlite3.connect(
                self.db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
        except sqlite3.Error as exc:
            raise RegistryError(f"cannot open registry database {self.db_path}: {exc}") from exc
        try:
            con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
            app_id = con.execute("PRAGMA application_id").fetchone()[0]
            if app_id not in (0, APPLICATION_ID):
                raise RegistryError(
                    f"{self.db_path} is an SQLite database of another program "
                    f"(application_id {app_id:#x}), not a meshmark registry"
                )
            mode = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise RegistryError(f"cannot switch {self.db_path} to WAL mode (got {mode!r})")
            con.execute("PRAGMA synchronous = NORMAL")
            with self._write(con):
                if app_id == 0:
                    tables = con.execute(
                        "SELECT name FROM sqlite_master WHERE type = 'table' AND name != "
                        "'sqlite_sequence'"
                    ).fetchall()
                    if tables and ("entries",) not in tables:
                        raise RegistryError(
                            f"{self.db_path} is an SQLite database without meshmark tables"
                        )
                    con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                    con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                for stmt in filter(str.strip, _SCHEMA.split(";")):
                    con.execute(stmt)
            version = con.execute("PRAGMA user_version").fetchone()[0]
            if version != SCHEMA_VERSION:
                raise RegistryError(
                    f"registry {self.db_path} has schema version {version}; this meshmark "
                    f"reads version {SCHEMA_VERSION}"
                )
        except RegistryError:
            con.close()
            raise
        except sqlite3.DatabaseError as exc:
            con.close()
            raise self._corrupt(exc) from exc
        return con

    @staticmethod
    @contextmanager
    def _write(con: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
        """``BEGIN IMMEDIATE`` … ``COMMIT`` (``ROLLBACK`` on any exception)."""
        con.execute("BEGIN IMMEDIATE")
        try:
            yield con
        except BaseException:
            con.execute("ROLLBACK")
            raise
        con.execute("COMMIT")

    def _query(self, sql: str, params: tuple = ()) -> list[tuple]:
        try:
            return self._con.execute(sql, params).fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from exc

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
        id_, name, sha, ext, nv, nf, created, dver = row
        return Entry(
            id=int(id_), name=name, sha256=sha, ext=ext, n_vertices=int(nv), n_faces=int(nf),
            created=created, descriptor_version=int(dver),
            object_path=self.objects / f"{sha}{ext}",
        )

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

        ``original``: path of the mesh file (copied byte for byte into ``objects/``).
        ``key_json``: the key document (must parse as a JSON object). ``descriptor``:
        (D,) float vector. Registering the same file with the same key again returns the
        existing entry (idempotent). Raises :class:`RegistryError` on bad input.
        """
        src = Path(original)
        if not src.is_file():
            raise RegistryError(f"original {src} is not a readable file")
        try:
            if not isinstance(json.loads(key_json), dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            raise RegistryError(f"key is not a JSON key document: {exc}") from exc
        desc = np.asarray(descriptor, dtype=np.float32).ravel()
        if desc.size == 0 or not np.all(np.isfinite(desc)):
            raise RegistryError("descriptor is empty or not finite")
        ext = src.suffix.lower()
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
            with self._write(self._con) as con:
                row = con.execute(
                    f"SELECT {self._COLUMNS} FROM entries WHERE sha256 = ? AND key_sha256 = ?",
                    (sha, key_sha),
                ).fetchone()
                if row is not None and final.exists():
                    return self._entry(row)
                os.replace(tmp, final)
                if row is not None:
                    return self._entry(row)
                cur = con.execute(
                    "INSERT INTO entries (name, sha256, ext, key_json, key_sha256, descriptor,"
                    " descriptor_version, n_vertices, n_faces, created)"
                    " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (name or src.name, sha, ext, key_json, key_sha, descriptor_to_blob(desc),
                     int(descriptor_version), int(n_vertices), int(n_faces), created),
                )
                new_id = cur.lastrowid
            return self.get(int(new_id))
        except sqlite3.DatabaseError as exc:
            raise self._corrupt(exc) from exc
        finally:
            tmp.unlink(missing_ok=True)

    def add_descriptors(
        self, rows: list[tuple[str, np.ndarray]], *, descriptor_version: int
    ) -> list[int]:
        """Insert descriptor-only rows ``(name, descriptor)`` in one transaction.

        For benchmarks and bulk imports of synthetic entries: no object file, an empty
        key ``{}``; their ``object_path`` does not exist. Returns the new ids.
        """
        created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        ids = []
        try:
            with self._write(self._con) as con:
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
            raise self._corrupt(exc) from exc
        return ids

    def get(self, entry_id: int) -> Entry:
        """The entry with this id; :class:`RegistryError` if there is none."""
        rows = self._query(f"SELECT {self._COLUMNS} FROM entries WHERE id = ?", (int(entry_id),))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        return self._entry(rows[0])

    def key_json(self, entry_id: int) -> str:
        """The stored key document (JSON text) of an entry."""
        rows = self._query("SELECT key_json FROM entries WHERE id = ?", (int(entry_id),))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        return rows[0][0]

    def descriptor(self, entry_id: int) -> np.ndarray:
        """The stored (D,) float32 descriptor of an entry."""
        rows = self._query("SELECT descriptor FROM entries WHERE id = ?", (int(entry_id),))
        if not rows:
            raise RegistryError(f"no registry entry with id {entry_id}")
        return blob_to_descriptor(rows[0][0])

    def list(self) -> list[Entry]:
        """All entries, oldest first."""
        return [self._entry(r) for r in self._query(
            f"SELECT {self._COLUMNS} FROM entries ORDER BY id")]

    def __len__(self) -> int:
        return int(self._query("SELECT COUNT(*) FROM entries")[0][0])

    def remove(self, entry_id: int) -> Entry:
        """Delete an entry (and its object file when no other entry uses it); returns it."""
        entry = self.get(entry_id)
        trash: Path | None = None
        try:
            with self._write(self._con) as con:
                con.execute("DELETE FROM entries WHERE id = ?", (entry.id,))
                others = con.execute(
                    "SELECT COUNT(*) FROM entries WHERE sha256 = ?", (entry.sha256,)
                ).fetchone()[0]
                if others == 0 and entry.object_path.exists():
                    trash = self.objects / f".trash-{uuid.uuid4().hex}"
                    os.replace(entry.object_path, trash)
        except BaseException as exc:
            if trash is not None and trash.exists():
                os.replace(trash, entry.object_path)
            if isinstance(exc, sqlite3.DatabaseError):
                raise self._corrupt(exc) from exc
            raise
        if trash is not None:
            trash.unlink(missing_ok=True)
        return entry

    # -- identification -----------------------------------------------------------------
    def all_descriptors(self, descriptor_version: int) -> tuple[np.ndarray, np.ndarray]:
        """All stored descriptors of one version, with one query.

        Returns ``(ids (N,) int64, descriptors (N, D) float32)``; entries whose descriptor
        has another version or length than the first are skipped.
        """
        rows = self._query(
            "SELECT id, descriptor FROM entries WHERE descriptor_version = ? ORDER BY id",
            (int(descriptor_version),),
        )
        if not rows:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.float32)
        size = len(rows[0][1])
        rows = [r for r in rows if len(r[1]) == size]
        ids = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
        blob = b"".join(r[1] for r in rows)
        return ids, np.frombuffer(blob, dtype="<f4").reshape(len(rows), size // 4)

    def identify(
        self, descriptor: np.ndarray, *, descriptor_version: int, distance, top: int = 5
    ) -> list[Match]:
        """The ``top`` entries closest to a suspect's descriptor, closest first.

        ``distance(query, database (N, L)) -> (N,)`` is the descriptor metric over the
        stored flat float32 blobs (e.g. :func:`meshmark.registry.descriptors.entry_distance` after
        a reshape to (N, R, D)). One query loads every descriptor; the comparison is
        vectorised. Errors of the metric (a shape mismatch) become :class:`RegistryError`.
        """
        ids, db = self.all_descriptors(descriptor_version)
        if len(ids) == 0:
            return []
        q = np.asarray(descriptor, dtype=np.float32)
        try:
            d = np.asarray(distance(q, db), dtype=np.float64)
        except ValueError as exc:
            raise RegistryError(f"registry descriptors do not fit the suspect's: {exc}") from exc
        order = np.argsort(d, kind="stable")[: max(0, int(top))]
        return [Match(self.get(int(ids[i])), float(d[i])) for i in order]

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check`` result ('ok' when healthy)."""
        return str(self._query("PRAGMA integrity_check")[0][0])

