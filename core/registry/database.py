"""Opening a registry's SQLite database safely (:class:`meshmark.registry.Registry` uses it).

* Whose file it is is decided before any write (:func:`inspect_database`): the 100-byte
  SQLite header is read as plain bytes (``application_id`` at offset 68), and only where
  that is not conclusive (no application id yet) a ``mode=ro`` connection looks at the
  tables. Another program's database is refused untouched — never switched to WAL.
* A ``"read"`` connection is ``query_only``. It is a read-write connection nonetheless,
  so that SQLite removes the ``-wal``/``-shm`` files it opened when it closes (a
  ``mode=ro`` connection would leave them behind): a read-only command leaves the folder
  as it found it.
* Every open runs ``PRAGMA quick_check`` (:func:`damage`): damage, even in index pages no
  query of ours reads, is "registry is damaged: <SQLite's message>".
"""

from __future__ import annotations

import sqlite3
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from ..errors import MeshmarkError

SCHEMA_VERSION = 1
APPLICATION_ID = 0x4D4D5247  # "MMRG": marks the file as a meshmark registry
BUSY_TIMEOUT_S = 30.0
MODES = ("create", "write", "read")
"""``create``: make the registry if there is none; ``write``: it must exist; ``read``: it
must exist and nothing is written."""

_SQLITE_MAGIC = b"SQLite format 3\x00"

SCHEMA = """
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

_TABLES = "SELECT name FROM sqlite_master WHERE type = 'table' AND name != 'sqlite_sequence'"


class RegistryError(MeshmarkError):
    """The registry cannot be used: corrupt database, unknown entry, bad key text, ..."""


def corrupt(db_path: Path, exc: Exception | str) -> RegistryError:
    """The error for a file SQLite cannot read as a database."""
    return RegistryError(
        f"registry database {db_path} is corrupt or not a meshmark registry ({exc})")


def foreign(db_path: Path, why: str) -> RegistryError:
    """The error for some other program's SQLite database."""
    return RegistryError(f"{db_path} is an SQLite database {why}, not a meshmark registry "
                         "(left untouched)")


def inspect_database(db_path: Path) -> str:
    """Whose database file is ``db_path``, decided without writing anything.

    Returns ``"missing"`` (no file), ``"empty"`` (an empty file or an SQLite database
    without tables) or ``"ours"``; raises :class:`RegistryError` for anything else.
    """
    try:
        st = db_path.stat()
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        raise RegistryError(f"cannot read registry database {db_path}: {exc}") from exc
    if not stat.S_ISREG(st.st_mode):  # a FIFO would block, a device never end
        raise RegistryError(f"registry database {db_path} is not a regular file")
    if st.st_size == 0:
        return "empty"
    try:
        with open(db_path, "rb") as f:
            header = f.read(100)
    except OSError as exc:
        raise RegistryError(f"cannot read registry database {db_path}: {exc}") from exc
    if len(header) < 100 or not header.startswith(_SQLITE_MAGIC):
        raise corrupt(db_path, "not an SQLite database")
    app_id = int.from_bytes(header[68:72], "big")
    if app_id == APPLICATION_ID:
        return "ours"
    if app_id != 0:
        raise foreign(db_path, f"of another program (application_id {app_id:#x})")
    # No application id in the file itself. Ours sets it in its first transaction, so
    # the file can be ours only while that transaction still sits in the write-ahead log.
    wal_format = header[18] == 2
    if wal_format and not Path(f"{db_path}-wal").exists():
        raise foreign(db_path, "of another program (no meshmark application_id)")
    # A mode=ro connection creates no file on a rollback-journal database, and the -wal
    # file of a WAL one exists already.
    try:
        con = sqlite3.connect(f"{db_path.resolve().as_uri()}?mode=ro", uri=True,
                              timeout=BUSY_TIMEOUT_S)
        try:
            app_id = con.execute("PRAGMA application_id").fetchone()[0]
            tables = con.execute(_TABLES).fetchall()
        finally:
            con.close()
    except sqlite3.DatabaseError as exc:
        raise corrupt(db_path, exc) from exc
    if app_id == APPLICATION_ID:
        return "ours"
    if app_id != 0:
        raise foreign(db_path, f"of another program (application_id {app_id:#x})")
    if tables:
        raise foreign(db_path, "without meshmark tables")
    return "empty"


def open_database(db_path: Path, *, mode: str, fresh: bool) -> sqlite3.Connection:
    """The registry's connection (autocommit; writes go through :func:`write`).

    ``fresh``: :func:`inspect_database` found no registry (``mode`` must be ``create``):
    the database is made one. Otherwise it is checked: ours, this schema version, sound.
    """
    try:
        con = sqlite3.connect(db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None,
                              check_same_thread=False)
    except sqlite3.Error as exc:
        raise RegistryError(f"cannot open registry database {db_path}: {exc}") from exc
    try:
        con.execute(f"PRAGMA busy_timeout = {int(BUSY_TIMEOUT_S * 1000)}")
        if mode == "read":
            con.execute("PRAGMA query_only = ON")
        if fresh:
            _create(con, db_path)
        _check(con, db_path, mode=mode)
    except RegistryError:
        con.close()
        raise
    except sqlite3.DatabaseError as exc:
        error = damage(con, db_path)
        con.close()
        raise (error or corrupt(db_path, exc)) from exc
    return con


def _create(con: sqlite3.Connection, db_path: Path) -> None:
    """Make an empty (or absent) database a registry: WAL, application id, schema."""
    journal = con.execute("PRAGMA journal_mode = WAL").fetchone()[0]
    if str(journal).lower() != "wal":
        raise RegistryError(f"cannot switch {db_path} to WAL mode (got {journal!r})")
    with write(con):
        # Checked again under the write lock: another process may have created the
        # registry (or something else) since inspect_database looked.
        app_id = con.execute("PRAGMA application_id").fetchone()[0]
        if app_id == 0:
            if con.execute(_TABLES).fetchall():
                raise foreign(db_path, "without meshmark tables")
            con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
            con.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
            for stmt in filter(str.strip, SCHEMA.split(";")):
                con.execute(stmt)
        elif app_id != APPLICATION_ID:
            raise foreign(db_path, f"of another program (application_id {app_id:#x})")


def _check(con: sqlite3.Connection, db_path: Path, *, mode: str) -> None:
    """An existing registry: ours, this schema version, and sound (quick_check)."""
    app_id = con.execute("PRAGMA application_id").fetchone()[0]
    if app_id != APPLICATION_ID:  # replaced since inspect_database looked
        raise foreign(db_path, f"of another program (application_id {app_id:#x})")
    version = con.execute("PRAGMA user_version").fetchone()[0]
    if version != SCHEMA_VERSION:
        raise RegistryError(f"registry {db_path} has schema version {version}; this "
                            f"meshmark reads version {SCHEMA_VERSION}")
    if mode != "read":
        con.execute("PRAGMA synchronous = NORMAL")
    error = damage(con, db_path)
    if error is not None:
        raise error
    if ("entries",) not in con.execute(_TABLES).fetchall():
        raise RegistryError(f"registry {db_path} has no 'entries' table")


def damage(con: sqlite3.Connection, db_path: Path) -> RegistryError | None:
    """SQLite's ``PRAGMA quick_check`` as one-line error; ``None`` when it says 'ok'."""
    try:
        rows = con.execute("PRAGMA quick_check(5)").fetchall()
        message = "; ".join(str(r[0]) for r in rows)
    except sqlite3.DatabaseError as exc:
        message = str(exc)
    if message == "ok":
        return None
    message = " ".join(message.split())  # one line
    if len(message) > 300:
        message = message[:297] + "..."
    return RegistryError(f"registry is damaged: {message} ({db_path})")


@contextmanager
def write(con: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    """``BEGIN IMMEDIATE`` … ``COMMIT`` (``ROLLBACK`` on any exception)."""
    con.execute("BEGIN IMMEDIATE")
    try:
        yield con
    except BaseException:
        con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")
