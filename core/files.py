"""Writing files: the one atomic writer and the one "may I write this file" check.

Every file meshmark writes — keys, marked meshes, copies of originals, reports —
goes through :class:`FileSet`: each file is written complete under a temporary name in
its target folder (same extension, so that writers that pick the format from the name,
like pymeshlab's, work), fsync'ed, and only when *all* of them are written are they
renamed onto their targets, in order. A reader therefore sees the old file or the whole
new one, never a part, and a command that promises several files leaves all or none.

An existing target is never replaced unless ``force``: the rename is then a hard link,
which fails atomically when the target appeared meanwhile (``os.replace`` with
``force``). The rename itself is made durable by an fsync of the folder.

A process killed with SIGKILL cannot clean up, so what it may leave is made harmless
and is cleaned by the next run that checks the same target (``check_target``):

* temporary files ``.<stem>.<pid>.<random>.tmp<ext>`` (hidden, never a target) whose
  process is gone and that are older than this run are removed;
* a group of several files is renamed under a commit journal
  ``.<name>.meshmark-commit.json`` beside each target, listing every target and the
  inode its new file has; the journals are removed when the ``with`` block ends
  successfully (after the command's last step, e.g. registering). A run killed before
  that leaves them: the next run that checks one of the targets removes exactly the
  files of that group that were renamed (same path, same inode), so the rerun of the
  same command succeeds instead of failing on a half-done result. The key is renamed
  last and removed first, so a key never exists without the mesh it belongs to.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import FileError

__all__ = ["FileSet", "atomic_write", "check_target", "clean_leftovers"]

Writer = Callable[[Path], None]
"""Writes a file's complete content at the (temporary) path it is given."""


def check_target(path: str | os.PathLike, *, force: bool = False,
                 protect: Iterable[str | os.PathLike] = ()) -> Path:
    """Fail before any work when ``path`` cannot or must not be written; return it.

    Refused: a missing folder, a directory, an existing file without ``force``, and —
    even with ``force`` unless it is the only way — a file that is one of ``protect``
    (the inputs: an input is never overwritten unless ``force``).
    """
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise FileError(f"cannot write {p}: folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise FileError(f"cannot write {p}: folder {folder} is not writable")
    clean_leftovers(p)
    if p.is_dir():
        raise FileError(f"cannot write {p}: it is a directory")
    if p.exists() and not force:
        for source in protect:
            try:
                same = os.path.samefile(p, source)
            except OSError:
                same = False
            if same:
                raise FileError(f"{p} is the input file; refusing to overwrite it "
                                "(use --force)")
        raise FileError(f"{p} exists; use --force to overwrite it")
    return p


#: A leftover (temporary file or commit journal) belongs to a killed run when the
#: process named in it is gone and it was last modified more than this many seconds
#: before the check: the age keeps a run on another machine (a shared folder, where its
#: process id means nothing here) safe while it writes.
STALE_AFTER = 2.0
JOURNAL_SUFFIX = ".meshmark-commit.json"


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, OverflowError):
        return True  # someone else's process, or cannot tell: leave its files alone
    return True


def _journal_path(path: Path) -> Path:
    return path.with_name(f".{path.name}{JOURNAL_SUFFIX}")


def _stale(mtime: float, pid_text: str) -> bool:
    return (mtime < time.time() - STALE_AFTER and pid_text.isdigit()
            and not _alive(int(pid_text)))


def clean_leftovers(path: str | os.PathLike) -> None:
    """Remove what a killed run left for target ``path``: its stale temporary files, and
    the files of an interrupted group commit (see the module docstring). Never raises."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    prefix, suffix = f".{p.stem}.", ".tmp" + p.suffix
    try:
        with os.scandir(folder) as entries:
            for entry in entries:
                name = entry.name
                if name.startswith(prefix) and name.endswith(suffix):
                    middle = name[len(prefix):-len(suffix)].split(".")
                    if len(middle) == 2 and _stale(entry.stat(follow_symlinks=False).st_mtime,
                                                   middle[0]):
                        os.unlink(entry.path)
    except OSError:
        pass
    journal = _journal_path(p)
    try:
        doc = json.loads(journal.read_text(encoding="utf-8"))
        if not _stale(journal.stat().st_mtime, str(doc["pid"])):
            return
        targets = [(Path(t), int(ino)) for t, ino in doc["targets"]]
    except (OSError, ValueError, KeyError, TypeError):
        return
    def ours(t: Path, ino: int) -> bool:
        try:
            return t.stat().st_ino == ino
        except OSError:
            return False

    try:  # the group never completed: remove what of it was renamed, the key first
        for t, ino in reversed(targets):
            if ours(t, ino):
                t.unlink()
        for t, _ in targets:
            _journal_path(t).unlink(missing_ok=True)
    except OSError:
        pass


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_path(path: Path) -> Path:
    """An empty temporary file next to ``path`` with its extension, and the permissions
    a plainly created file gets (mkstemp makes it 0600)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.{os.getpid()}.", suffix=".tmp" + path.suffix,
                                dir=path.parent if str(path.parent) else ".")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    finally:
        os.close(fd)
    return Path(name)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _commit(tmp: Path, path: Path, force: bool) -> None:
    """Move the finished temporary file onto ``path`` (no-clobber unless ``force``)."""
    if force:
        os.replace(tmp, path)
    else:
        try:
            os.link(tmp, path)  # atomic, and fails if path appeared meanwhile
        except FileExistsError:
            raise FileError(f"{path} exists; use --force to overwrite it") from None
        except OSError:  # a file system without hard links
            if path.exists():
                raise FileError(f"{path} exists; use --force to overwrite it") from None
            os.replace(tmp, path)
        else:
            os.unlink(tmp)
    try:  # make the rename itself durable (not every platform allows a folder fsync)
        _fsync(path.parent if str(path.parent) else Path("."))
    except OSError:
        pass


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class FileSet:
    """Files written all or nothing.

    ``add(path, writer)`` checks the target at once and runs ``writer`` on a temporary
    name beside it; ``commit()`` renames every file onto its target in the order they
    were added; leaving the ``with`` block without ``commit()`` (or by an exception)
    removes every temporary file and every target this set already renamed, so nothing
    of a failed command remains. After a successful ``commit()`` the files stay.
    """

    def __init__(self, *, force: bool = False, protect: Iterable[str | os.PathLike] = ()):
        self.force = force
        self.protect = list(protect)
        self._pending: list[tuple[Path, Path]] = []
        self._committed: list[Path] = []
        self._journals: list[Path] = []
        self._folders: list[Path] = []  # created by add(make_folders=True), outermost first
        self._done = False

    def check(self, path: str | os.PathLike) -> Path:
        """Check a target of this set without writing it (fail before expensive work)."""
        p = check_target(path, force=self.force, protect=self.protect)
        if any(os.path.abspath(p) == os.path.abspath(q) for q, _ in self._pending):
            raise FileError(f"{p} is given twice as an output")
        return p

    def add(self, path: str | os.PathLike, writer: Writer, *,
            make_folders: bool = False) -> Path:
        """Write ``path``'s content under a temporary name now (renamed at ``commit``).

        make_folders: create the missing folders of ``path`` first (a side file copied
        with its relative path, e.g. ``textures/wood.png``); they belong to this set and
        are removed again, when left empty, if it is not committed.
        Raises FileError (one line naming the file) when it cannot be written: no
        permission, a full disk, a folder that vanished.
        """
        if make_folders:
            self._make_folders(Path(path).parent)
        p = self.check(path)
        try:
            tmp = _temp_path(p)
        except OSError as exc:
            raise FileError(f"cannot write {p}: {exc.strerror or exc}") from None
        self._pending.append((p, tmp))
        try:
            writer(tmp)
            _fsync(tmp)
        except OSError as exc:
            raise FileError(f"cannot write {p}: {exc.strerror or exc}") from None
        return p

    def add_bytes(self, path: str | os.PathLike, data: bytes | str, *,
                  make_folders: bool = False) -> Path:
        payload = data.encode("utf-8") if isinstance(data, str) else bytes(data)
        return self.add(path, lambda tmp: tmp.write_bytes(payload), make_folders=make_folders)

    def _make_folders(self, folder: Path) -> None:
        missing = []
        while str(folder) and not folder.exists():
            missing.append(folder)
            folder = folder.parent
        for f in reversed(missing):
            try:
                f.mkdir()
            except OSError as exc:
                raise FileError(f"cannot create folder {f}: {exc.strerror or exc}") from None
            self._folders.append(f)

    def commit(self) -> list[Path]:
        """Rename every file onto its target, in the order added (the key last)."""
        try:
            self._journals = self._write_journals() if len(self._pending) > 1 else []
            for path, tmp in self._pending:
                _commit(tmp, path, self.force)
                self._committed.append(path)
        except OSError as exc:
            raise FileError(f"cannot write {exc.filename or 'the output'}: "
                            f"{exc.strerror or exc}") from None
        self._done = True
        return list(self._committed)

    def _write_journals(self) -> list[Path]:
        """One commit journal beside each target (see the module docstring)."""
        doc = json.dumps({"pid": os.getpid(), "targets": [
            [os.path.abspath(path), os.stat(tmp).st_ino] for path, tmp in self._pending]})
        journals = []
        for path, _ in self._pending:
            journal = _journal_path(path)
            tmp = _temp_path(journal)
            tmp.write_text(doc, encoding="utf-8")
            _fsync(tmp)
            os.replace(tmp, journal)
            journals.append(journal)
        return journals

    def rollback(self) -> None:
        """Remove what this set wrote: temporary files, and targets already renamed —
        in reverse order, so the key (renamed last) goes first."""
        for path, tmp in reversed(self._pending):
            tmp.unlink(missing_ok=True)
            if path in self._committed:
                path.unlink(missing_ok=True)
            _journal_path(path).unlink(missing_ok=True)
        self._committed.clear()
        for folder in reversed(self._folders):  # innermost first; only if left empty
            try:
                folder.rmdir()
            except OSError:
                pass
        self._folders.clear()

    def __enter__(self) -> FileSet:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None or not self._done:
            self.rollback()
        else:
            for _, tmp in self._pending:  # a hard-link commit already removed it
                tmp.unlink(missing_ok=True)
            # the group is complete only now (the last step inside the block, e.g.
            # registering, succeeded too): until here a kill leaves the journals, and
            # the next run removes the whole group
            for journal in self._journals:
                journal.unlink(missing_ok=True)


def atomic_write(path: str | os.PathLike, data: bytes | str, *, force: bool = False) -> Path:
    """Write ``data`` (str is UTF-8 encoded) to ``path`` atomically; see :class:`FileSet`.

    Raises ``FileError`` when the folder does not exist, ``path`` is a directory, or it
    exists and ``force`` is False. Nothing is left behind on failure.
    """
    with FileSet(force=force) as files:
        p = files.add_bytes(path, data)
        files.commit()
    return p
