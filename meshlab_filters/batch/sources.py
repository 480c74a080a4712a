"""What a batch works on: the items of files, folders and manifests, their names, their
bytes, and the rows of a ``batch verify`` manifest.

Every item gets a *name*: its path relative to the folder it was found in (a file given
directly, or listed in a manifest outside the manifest's folder, is named by its file
name). ``batch embed`` writes ``OUT/<name>`` and ``OUT/<name without extension>.key.json``
(:func:`key_name`); two items that would write the same file are refused before any work
starts (:func:`check_names`).
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from meshmark.errors import MeshmarkError

MESH_EXTENSIONS = ("obj", "off", "ply", "stl")
"""Extensions (lower case, no dot) that a folder search picks up."""

MANIFEST_EXTENSIONS = ("csv", "json")
"""A SOURCE with one of these extensions is a manifest, not a mesh."""

KEY_SUFFIX = ".key.json"

MAX_ITEM_BYTES = 2 << 30
"""Input files above 2 GiB are failed rows, not work items (bytes travel to a worker)."""

MAX_MANIFEST_BYTES = 64 << 20
"""A manifest above 64 MiB is refused (bounded cost of untrusted input, SPEC §5)."""


@dataclass(frozen=True)
class Source:
    """One input file: its path and its batch name (relative POSIX path, with extension)."""

    path: Path
    name: str


def _ext(path: Path) -> str:
    return path.suffix.lower().lstrip(".")


def _read_manifest(path: Path, columns: Sequence[str]) -> list[dict[str, str]]:
    """Rows of a manifest as dicts with (at least) the ``columns`` set.

    CSV: a header row naming the columns (``path`` for embed/scan; ``original``,
    ``suspect``, ``key`` for verify), one item per row, blank rows ignored. JSON: a list of
    strings (the first column) or of objects with those keys.
    """
    try:
        size = path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise MeshmarkError(f"manifest {path} is {size} bytes; at most "
                                f"{MAX_MANIFEST_BYTES} are read")
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise MeshmarkError(f"cannot read manifest {path}: {exc}") from None
    rows: list[dict[str, str]] = []
    if _ext(path) == "json":
        try:
            doc = json.loads(text)
        except ValueError as exc:
            raise MeshmarkError(f"manifest {path} is not valid JSON: {exc}") from None
        if not isinstance(doc, list):
            raise MeshmarkError(f"manifest {path} must be a JSON list")
        for i, entry in enumerate(doc):
            if isinstance(entry, str):
                entry = {columns[0]: entry}
            if not isinstance(entry, dict) or not all(
                    isinstance(entry.get(c), str) and entry.get(c) for c in columns):
                raise MeshmarkError(f"manifest {path} entry {i}: expected a path string or "
                                    f"an object with string fields {', '.join(columns)}")
            rows.append({k: v for k, v in entry.items() if isinstance(v, str)})
        return rows
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in columns if c not in header]
    if missing:
        raise MeshmarkError(f"manifest {path} has no column {', '.join(missing)} "
                            f"(header: {', '.join(header) or 'none'})")
    reader.fieldnames = header
    for line, row in enumerate(reader, start=2):
        clean = {k: (v or "").strip() for k, v in row.items() if isinstance(k, str)}
        if not any(clean.values()):
            continue
        empty = [c for c in columns if not clean.get(c)]
        if empty:
            raise MeshmarkError(f"manifest {path} line {line}: empty {', '.join(empty)}")
        rows.append(clean)
    return rows


def read_verify_manifest(manifest: Path) -> list[dict[str, str]]:
    """The rows of a ``batch verify`` manifest (columns ``original``, ``suspect``, ``key``).
    Raises :class:`MeshmarkError` when it is unreadable, malformed or empty."""
    rows = _read_manifest(manifest, ("original", "suspect", "key"))
    if not rows:
        raise MeshmarkError(f"manifest {manifest} lists no rows")
    return rows


def manifest_path(manifest: Path, value: str) -> Path:
    """A manifest entry's path; relative ones are relative to the manifest's folder."""
    p = Path(value).expanduser()
    return p if p.is_absolute() else manifest.parent / p


def _name_in(root: Path, path: Path) -> str:
    """Path of ``path`` relative to ``root`` when inside it, else its file name."""
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.name


def discover(sources: Sequence[str | os.PathLike], *,
             exclude: Path | None = None) -> list[Source]:
    """Every input item of SOURCES (files, folders searched recursively, manifests).

    Folders yield the files with an extension of :data:`MESH_EXTENSIONS` (case-insensitive,
    hidden files and folders skipped), in sorted order; a manifest's ``path`` column
    (CSV) or list (JSON) yields its entries (missing files become failed rows later, so
    that one bad row does not stop the batch). Raises :class:`MeshmarkError` when a
    SOURCE does not exist or nothing was found. Files under ``exclude`` (the output
    folder, when it lies inside a source folder) are not items.
    """
    found: list[Source] = []
    skip = exclude.resolve() if exclude is not None else None
    for s in sources:
        p = Path(s).expanduser()
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                rel = f.relative_to(p)
                if any(part.startswith(".") for part in rel.parts):
                    continue  # our own temp files and journal, editors' dot files
                if skip is not None and f.resolve().is_relative_to(skip):
                    continue
                if f.is_file() and _ext(f) in MESH_EXTENSIONS:
                    found.append(Source(f, rel.as_posix()))
        elif p.is_file() and _ext(p) in MANIFEST_EXTENSIONS:
            for row in _read_manifest(p, ("path",)):
                f = manifest_path(p, row["path"])
                found.append(Source(f, row.get("name") or _name_in(p.parent, f)))
        elif p.exists():
            found.append(Source(p, p.name))
        else:
            raise MeshmarkError(f"source {p} does not exist")
    unique: dict[tuple[str, str], Source] = {}
    for src in found:  # a file reached twice under one name (folder + manifest) is one item
        unique.setdefault((str(src.path.resolve()), src.name), src)
    found = list(unique.values())
    if not found:
        raise MeshmarkError("no mesh files found in the given sources (searched for "
                            f"{', '.join('.' + e for e in MESH_EXTENSIONS)})")
    return found


def key_name(name: str) -> str:
    """Batch key file name of an item name: ``a/b/cow.obj`` -> ``a/b/cow.key.json``."""
    stem = name.rsplit(".", 1)[0] if "." in name.rsplit("/", 1)[-1] else name
    return stem + KEY_SUFFIX


def check_names(items: Sequence[Source]) -> None:
    """Refuse two items that would write the same output (or key) file.

    Compared case-insensitively (two names that differ only in case are one file on
    macOS and Windows), and a name must stay inside the output folder.
    """
    seen: dict[str, str] = {}
    for it in items:
        parts = Path(it.name).parts
        if Path(it.name).is_absolute() or ".." in parts or not parts:
            raise MeshmarkError(f"item name {it.name!r} ({it.path}) leaves the output folder")
        if it.name.endswith(KEY_SUFFIX) or Path(it.name).name.startswith("."):
            raise MeshmarkError(f"item name {it.name!r} ({it.path}) is reserved for batch "
                                "files")
        for target in {it.name, key_name(it.name)}:
            folded = target.casefold()
            if folded in seen and seen[folded] != str(it.path):
                raise MeshmarkError(
                    f"name collision: {seen[folded]} and {it.path} would both write "
                    f"{target} (rename one, or give them separate batches)")
            seen[folded] = str(it.path)


def read_input(path: Path) -> bytes:
    """The bytes of one input file for a work item (regular files only: FIFOs and devices
    are not read; at most :data:`MAX_ITEM_BYTES`). Raises :class:`MeshmarkError`."""
    if not path.is_file():
        why = "it is not a regular file" if path.exists() else "file does not exist"
        raise MeshmarkError(f"cannot read {path}: {why}")
    size = path.stat().st_size
    if size > MAX_ITEM_BYTES:
        raise MeshmarkError(f"cannot read {path}: {size} bytes, more than the batch limit "
                            f"of {MAX_ITEM_BYTES}")
    return path.read_bytes()
