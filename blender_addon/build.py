"""Build the meshmark Blender extension zips (one per platform) under ``dist/``.

    python blender_addon/build.py                         # all 4 platforms, cp311 + cp313
    python blender_addon/build.py --platform linux-x64 --python 3.11

What it does, without a Blender binary:

1. downloads (once, into the git-ignored cache ``blender_addon/wheels/``) the unmodified
   wheels of :data:`PINNED` — scipy and pymetis, and jinja2, matplotlib and their runtime
   dependencies for the report — for each platform and Python version with
   ``pip download --only-binary=:all: --no-deps``; numpy is never bundled (Blender
   ships it);
2. stages the extension in ``build/blender_extension/meshmark/``: the add-on modules,
   a copy of the core as ``vendor/meshmark`` (absolute ``meshmark.`` imports made
   relative, so the copy never collides with an installed meshmark; without the
   registry; the report's template with it), the wheels, and
   the manifest with ``platforms`` and ``wheels`` filled in;
3. runs the extension build tool shipped inside the bpy wheel
   (``bpy/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py build
   --split-platforms``), which writes ``dist/meshmark-<version>-<platform>.zip``
   with each zip's manifest listing only that platform's wheels.

Blender 4.2-5.0 run Python 3.11 and Blender 5.1 runs Python 3.13; Blender installs
from a zip only the wheels that match its own Python version.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CORE_DIR = ROOT / "core"
CORE_DATA_ROOT = CORE_DIR
DEFAULT_CACHE = HERE / "wheels"
DEFAULT_STAGE = ROOT / "build" / "blender_extension"
DEFAULT_DIST = ROOT / "dist"

#: Pinned so every platform zip carries the same versions (all exist for cp311 and cp313):
#: scipy and pymetis (which imports typing_extensions) for the library; jinja2,
#: matplotlib and every runtime dependency of theirs for the report (``meshmark.report``:
#: Save Report). Blender installs wheels without resolving dependencies, so the list must
#: be closed (tests/test_blender.py checks it against the packages' metadata). numpy is
#: Blender's own, never bundled.
PINNED = {
    "scipy": "1.17.1", "pymetis": "2025.2.2", "typing-extensions": "4.16.0",
    "jinja2": "3.1.6", "markupsafe": "3.0.4",
    "matplotlib": "3.11.2", "contourpy": "1.3.3", "cycler": "0.12.1", "fonttools": "4.69.1",
    "kiwisolver": "1.5.1", "packaging": "26.4", "pillow": "13.0.0", "pyparsing": "3.3.3",
    "python-dateutil": "4.0.0", "tzdata": "2026.6",
}
#: Packages without which the core cannot load at all (the others serve the report).
ESSENTIAL = ("scipy",)

#: Blender platform -> the pip ``--platform`` tag to resolve wheels for. pip expands a
#: macOS tag to the older ones (macosx_12_0 covers 11_0 and 10_x) but not a
#: ``manylinux_2_28`` one: the Linux downloads also pass :data:`OLDER_LINUX_TAGS`
#: (matplotlib and kiwisolver publish manylinux_2_17/manylinux2014 wheels only). Caps:
#: Blender 4.2+ needs glibc 2.28 on Linux; scipy's arm64 macOS wheels need macOS 12.
PLATFORM_TAGS = {
    "linux-x64": "manylinux_2_28_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_12_0_arm64",
    "macos-x64": "macosx_11_0_x86_64",
}
#: glibc 2.17 … 2.27 tags that a manylinux_2_28 system also runs.
OLDER_LINUX_TAGS = tuple(f"manylinux_2_{m}_x86_64" for m in range(27, 16, -1)) + (
    "manylinux2014_x86_64",)
PYTHONS = ("3.11", "3.13")

#: Add-on modules that go into the extension: every module but build.py itself (the
#: wheel cache is a folder, not copied).
ADDON_FILES = tuple(sorted(p.name for p in HERE.glob("*.py") if p.name != "build.py"))


class BuildError(RuntimeError):
    """The build cannot go on; the message says why."""


@dataclass
class WheelSet:
    """The wheels found for a platform, and the packages that have no wheel there."""

    platform: str
    wheels: list[Path]
    missing: list[str]


def blender_ext_tool() -> Path:
    """Path of ``blender_ext.py`` inside the installed bpy wheel (bpy is not imported)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("the bpy wheel is not installed: pip install bpy")
    base = Path(next(iter(spec.submodule_search_locations)))
    found = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise BuildError(f"blender_ext.py not found under {base}")
    return found[-1]


def _normalized(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def _wheel_matches(name: str, package: str, version: str, py: str) -> bool:
    """Whether wheel file ``name`` is ``package==version`` for CPython ``py`` ("3.11"):
    a ``cpXY-cpXY`` (or ``abi3``) build, or a pure ``py3``/``py2.py3-none`` one."""
    if not name.endswith(".whl"):
        return False
    parts = name[:-4].split("-")
    if len(parts) not in (5, 6):
        return False
    dist, ver, pytag, abi = parts[0], parts[1], parts[-3], parts[-2]
    if _normalized(dist) != _normalized(package) or ver != version:
        return False
    cp = "cp" + py.replace(".", "")
    tags = pytag.split(".")
    return (cp in tags and abi in (cp, "abi3", "none")) or (
        abi == "none" and any(t in ("py3", f"py{py.replace('.', '')}") for t in tags))


def platform_options(platform: str) -> list[str]:
    """The ``--platform`` options of ``pip download`` for a Blender platform."""
    tags = [PLATFORM_TAGS[platform]]
    if platform.startswith("linux"):
        tags += OLDER_LINUX_TAGS
    return [opt for t in tags for opt in ("--platform", t)]


def download_wheels(platform: str, pythons: tuple[str, ...], cache: Path,
                    offline: bool = False) -> WheelSet:
    """Fetch (or find in ``cache``) the :data:`PINNED` wheels for one platform.

    A package with no wheel for the platform (pymetis has none for Windows) is listed
    in ``missing`` instead of failing; a download error (no network) raises BuildError.
    A pure-Python wheel serves every platform and Python version (it is listed once).
    """
    cache.mkdir(parents=True, exist_ok=True)
    wheels: list[Path] = []
    missing: list[str] = []
    for py in pythons:
        for package, version in PINNED.items():
            if platform.startswith("linux"):
                pattern_ok = lambda n: "linux" in n or n.endswith("-any.whl")  # noqa: E731
            elif platform.startswith("windows"):
                pattern_ok = lambda n: "win_amd64" in n or n.endswith("-any.whl")  # noqa: E731
            else:
                arch = "arm64" if platform.endswith("arm64") else "x86_64"
                pattern_ok = lambda n, a=arch: n.endswith("-any.whl") or (  # noqa: E731
                    "macosx" in n and (a in n or "universal2" in n))

            def cached(package: str = package, version: str = version, py: str = py,
                       ok=pattern_ok) -> list[Path]:
                return [p for p in sorted(cache.glob("*.whl"))
                        if _wheel_matches(p.name, package, version, py) and ok(p.name)]

            hits = cached()
            # a platform build is preferred to a pure one (fonttools ships both)
            hits.sort(key=lambda p: p.name.endswith("-any.whl"))
            if not hits and not offline:
                cmd = [sys.executable, "-m", "pip", "download", "--only-binary=:all:",
                       "--no-deps", *platform_options(platform), "--python-version", py,
                       "--implementation", "cp", "--abi", "cp" + py.replace(".", ""),
                       "-d", str(cache), f"{package}=={version}"]
                proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
                if proc.returncode != 0:
                    text = proc.stdout + proc.stderr
                    if "No matching distribution" in text or "from versions: none" in text:
                        missing.append(f"{package} (cp{py.replace('.', '')})")
                        continue
                    raise BuildError(
                        f"pip download {package}=={version} for {platform} cp{py} failed: "
                        + text.strip().splitlines()[-1]
                    )
                hits = sorted(cached(), key=lambda p: p.name.endswith("-any.whl"))
            if not hits:
                missing.append(f"{package} (cp{py.replace('.', '')})")
            if hits and hits[0] not in wheels:  # a pure wheel serves both Pythons
                wheels.append(hits[0])
    return WheelSet(platform, wheels, missing)


_ABS_FROM = re.compile(r"^(?P<indent>\s*)from\s+meshmark(?P<rest>(\.[\w.]+)?)\s+import\b", re.M)
_ABS_IMPORT = re.compile(r"^\s*import\s+meshmark\b", re.M)
_FORBIDDEN = re.compile(r"^\s*(import|from)\s+(bpy|pymeshlab)\b", re.M)


def relativize_core_source(text: str, depth: int, filename: str = "<core>") -> str:
    """Rewrite ``from meshmark.x import y`` to ``from .x import y`` (``depth`` = package level).

    ``import meshmark...`` cannot be rewritten faithfully and fails the build, and so
    does any bpy or pymeshlab import (the core must stay front-end free).
    """
    if _FORBIDDEN.search(text):
        raise BuildError(f"{filename}: the core must not import bpy or pymeshlab")
    if _ABS_IMPORT.search(text):
        raise BuildError(f"{filename}: 'import meshmark...' cannot be bundled; "
                         "use 'from meshmark.x import y' or a relative import")
    dots = "." * (depth + 1)

    def repl(m: re.Match[str]) -> str:
        rest = m.group("rest") or ""
        target = dots + rest[1:] if rest else dots
        return f"{m.group('indent')}from {target} import"

    return _ABS_FROM.sub(repl, text)


#: Sub-packages of the core that the extension leaves out: the owner registry (the add-on
#: never calls it). The report goes in (Save Report, the heat map, the MRMS budget) with
#: the evaluation it measures with (numpy/scipy: ``report.distortion`` uses
#: ``evaluation.msdm2.closest_points``); its jinja2 and matplotlib come as wheels.
LEFT_OUT = ("registry",)
#: Data files of the core that go with its modules (the report's template).
CORE_DATA = ("report/templates/*.j2",)


def copy_core(dest: Path) -> int:
    """Copy ``core/`` to ``dest`` (a package), imports relativized, without the
    sub-packages of :data:`LEFT_OUT`; return the file count."""
    if not (CORE_DIR / "__init__.py").is_file():
        raise BuildError(f"no core package at {CORE_DIR}")
    count = 0
    for src in sorted(CORE_DIR.rglob("*.py")):
        rel_parts = src.relative_to(CORE_DIR).parts
        if "__pycache__" in src.parts or rel_parts[0] in LEFT_OUT:
            continue
        rel = src.relative_to(CORE_DIR)
        out = dest / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(relativize_core_source(src.read_text(encoding="utf-8"),
                                              len(rel.parts) - 1, str(rel)), encoding="utf-8")
        count += 1
    for pattern in CORE_DATA:
        for src in sorted(CORE_DATA_ROOT.glob(pattern)):
            out = dest / src.relative_to(CORE_DATA_ROOT)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, out)
            count += 1
    return count


def stage(stage_root: Path, wheel_sets: list[WheelSet]) -> Path:
    """Lay out the extension source folder that blender_ext.py builds from."""
    src = stage_root / "meshmark"
    if src.exists():
        shutil.rmtree(src)
    src.mkdir(parents=True)
    for name in ADDON_FILES:
        shutil.copy2(HERE / name, src / name)
    vendor = src / "vendor"
    vendor.mkdir()
    (vendor / "__init__.py").write_text(
        '"""Bundled copy of the meshmark core (made by build.py; do not edit)."""\n'
    )
    copy_core(vendor / "meshmark")
    (src / "wheels").mkdir()
    wheel_paths: list[str] = []
    for ws in wheel_sets:
        for whl in ws.wheels:
            target = src / "wheels" / whl.name
            if not target.exists():
                shutil.copy2(whl, target)
                wheel_paths.append(f"./wheels/{whl.name}")
    manifest = (HERE / "blender_manifest.toml").read_text(encoding="utf-8")
    if re.search(r"^\s*(platforms|wheels)\s*=", manifest, re.M):
        raise BuildError("blender_manifest.toml must not set platforms/wheels (build.py does)")
    platforms = ", ".join(f'"{ws.platform}"' for ws in wheel_sets)
    wheels = ",\n".join(f'  "{w}"' for w in wheel_paths)
    head, sep, tail = manifest.partition("\n[")
    generated = (f"platforms = [{platforms}]\n"
                 f"wheels = [\n{wheels}\n]\n")
    (src / "blender_manifest.toml").write_text(
        head.rstrip("\n") + "\n\n" + generated + (sep + tail if sep else ""), encoding="utf-8"
    )
    return src


def run_blender_ext(src: Path, dist: Path) -> list[Path]:
    """Build the per-platform zips with the bpy wheel's blender_ext.py; return them."""
    dist.mkdir(parents=True, exist_ok=True)
    tool = blender_ext_tool()
    proc = subprocess.run(
        [sys.executable, str(tool), "build", "--source-dir", str(src),
         "--output-dir", str(dist), "--split-platforms"],
        capture_output=True, text=True, timeout=900,
    )
    if proc.returncode != 0 or "FATAL_ERROR" in proc.stdout:
        raise BuildError("blender_ext build failed:\n" + proc.stdout + proc.stderr)
    created = re.findall(r'created: "([^"]+)"', proc.stdout)
    built = re.findall(r"building: (\S+\.zip)", proc.stdout)
    zips = [dist / name for name in built] if built else [Path(p) for p in created]
    for z in zips:
        check = subprocess.run([sys.executable, str(tool), "validate", str(z)],
                               capture_output=True, text=True, timeout=300)
        if check.returncode != 0 or "FATAL_ERROR" in check.stdout:
            raise BuildError(f"blender_ext validate {z.name} failed:\n{check.stdout}")
    return zips


def build(platforms: list[str], pythons: tuple[str, ...], *, cache: Path = DEFAULT_CACHE,
          dist: Path = DEFAULT_DIST, stage_root: Path = DEFAULT_STAGE,
          offline: bool = False, log=print) -> list[Path]:
    """Download the wheels, stage and build; return the zip paths."""
    for p in platforms:
        if p not in PLATFORM_TAGS:
            raise BuildError(f"unknown platform {p!r} (one of {', '.join(PLATFORM_TAGS)})")
    sets = []
    for p in platforms:
        ws = download_wheels(p, pythons, cache, offline=offline)
        essential = [m for m in ws.missing if m.split(" ")[0] in ESSENTIAL]
        if essential:
            raise BuildError(f"no wheel for {p}: {', '.join(essential)}")
        if ws.missing:
            log(f"warning: {p}: no wheel for {', '.join(ws.missing)} on PyPI; the zip is "
                "built without it (pymetis: embedding falls back to the geometric "
                "partitioner; a report dependency: Save Report says it is unavailable)")
        log(f"{p}: " + ", ".join(w.name for w in ws.wheels))
        sets.append(ws)
    src = stage(stage_root, sets)
    zips = run_blender_ext(src, dist)
    for z in zips:
        log(f"built {z} ({z.stat().st_size / 1e6:.1f} MB)")
    return zips


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; exit 0 on success, 1 with one line on failure."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--platform", action="append", choices=sorted(PLATFORM_TAGS),
                    help="platform to build (repeatable; default: all four)")
    ap.add_argument("--python", action="append", choices=PYTHONS,
                    help="Python version to bundle wheels for (repeatable; default: both)")
    ap.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="wheel cache folder")
    ap.add_argument("--dist", type=Path, default=DEFAULT_DIST, help="output folder")
    ap.add_argument("--stage", type=Path, default=DEFAULT_STAGE, help="staging folder")
    ap.add_argument("--offline", action="store_true", help="use cached wheels only")
    args = ap.parse_args(argv)
    try:
        build(args.platform or list(PLATFORM_TAGS), tuple(args.python or PYTHONS),
              cache=args.cache, dist=args.dist, stage_root=args.stage, offline=args.offline)
    except BuildError as exc:
        print(f"build.py: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
