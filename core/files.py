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
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import FileError

__all__ = ["FileSet", "atomic_write", "check_target"]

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


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_path(path: Path) -> Path:
    """An empty temporary file next to ``path`` with its extension, and the permissions
    a plainly created file gets (mkstemp makes it 0600)."""
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + path.suffix,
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
        """Check ``path``, run ``writer`` on a temporary name beside it; return ``path``.

        make_folders: create the missing folders of ``path`` first (a side file copied
        with its relative path, e.g. ``textures/wood.png``); they belong to this set and
        are removed again, when left empty, if it is not committed.
        """
        if make_folders:
            self._make_folders(Path(path).parent)
        p = self.check(path)
        tmp = _temp_path(p)
        self._pending.append((p, tmp))
        writer(tmp)
        _fsync(tmp)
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
        for path, tmp in self._pending:
            _commit(tmp, path, self.force)
            self._committed.append(path)
        self._done = True
        return list(self._committed)

    def rollback(self) -> None:
        """Remove what this set wrote: temporary files, and targets already renamed."""
        for path, tmp in self._pending:
            tmp.unlink(missing_ok=True)
            if path in self._committed:
                path.unlink(missing_ok=True)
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


def atomic_write(path: str | os.PathLike, data: bytes | str, *, force: bool = False) -> Path:
    """Write ``data`` (str is UTF-8 encoded) to ``path`` atomically; see :class:`FileSet`.

    Raises ``FileError`` when the folder does not exist, ``path`` is a directory, or it
    exists and ``force`` is False. Nothing is left behind on failure.
    """
    with FileSet(force=force) as files:
        p = files.add_bytes(path, data)
        files.commit()
    return p
