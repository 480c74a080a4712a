"""Find the meshmark core: the copy bundled in the extension, else the installed one.

The built extension carries a copy of ``core/`` as the sub-package ``vendor/meshmark``
(``build.py`` puts it there, with its imports made relative), so an installed
extension never depends on what else is on ``sys.path``. When the add-on runs from the
repository (tests, development) there is no ``vendor`` folder and the ``meshmark``
package installed in the environment (the project's editable install) is used.
"""

from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path
from types import ModuleType

_CORE: ModuleType | None = None
_DEFAULTS: ModuleType | None = None
#: "bundled" or "environment" once the core has been loaded.
CORE_SOURCE: str = ""


class CoreUnavailableError(ImportError):
    """Neither the bundled nor an installed meshmark core could be imported."""


def load_core() -> ModuleType:
    """Return the ``meshmark`` module (bundled copy first, installed package second).

    Raises ``CoreUnavailableError`` with the reasons of both attempts when neither
    imports, for example when a bundled wheel (scipy, pymetis) does not exist for
    this platform.
    """
    global _CORE, CORE_SOURCE
    if _CORE is not None:
        return _CORE
    errors: list[str] = []
    package = __package__ or ""
    try:
        _CORE = importlib.import_module(".vendor.meshmark", package)
        CORE_SOURCE = "bundled"
        return _CORE
    except ModuleNotFoundError as exc:
        # Only "the vendor copy is not there" may fall through; a bundled copy that
        # exists but fails to import (missing scipy, ...) is reported below.
        if exc.name not in (f"{package}.vendor", f"{package}.vendor.meshmark"):
            errors.append(f"bundled core: {exc}")
    except ImportError as exc:
        errors.append(f"bundled core: {exc}")
    try:
        _CORE = importlib.import_module("meshmark")
        CORE_SOURCE = "environment"
        return _CORE
    except ImportError as exc:
        errors.append(f"installed core: {exc}")
    raise CoreUnavailableError(
        "the meshmark core cannot be imported (" + "; ".join(errors) + ")"
    )


def core_defaults() -> ModuleType:
    """The core's ``defaults`` module, read without importing the core.

    ``defaults.py`` is plain constants (no imports), so the panels' properties and the
    API's keyword defaults come from the one source even before numpy and scipy load —
    at add-on registration — and even when the core cannot be imported at all.
    """
    global _DEFAULTS
    if _DEFAULTS is not None:
        return _DEFAULTS
    package = __package__ or ""
    # the bundled copy first (vendor/meshmark/defaults.py), then the installed package
    places = [(f"{package}.vendor", ("meshmark", "defaults.py")), ("meshmark", ("defaults.py",))]
    path = None
    for name, rel in places:
        try:
            spec = importlib.util.find_spec(name)  # imports only the parent packages
        except (ImportError, ValueError):
            spec = None
        if spec is None or not spec.submodule_search_locations:
            continue
        candidate = Path(next(iter(spec.submodule_search_locations)), *rel)
        if candidate.is_file():
            path = candidate
            break
    if path is None:
        raise CoreUnavailableError("the meshmark core's defaults.py cannot be found")
    spec = importlib.util.spec_from_file_location("meshmark_defaults", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _DEFAULTS = module
    return module


def core_module(name: str) -> ModuleType:
    """A sub-module of the core (``"formats"``, ``"usecases"``, ...), from the same copy
    that :func:`load_core` found."""
    return importlib.import_module(f"{load_core().__name__}.{name}")


def core_error_types() -> tuple[type[BaseException], ...]:
    """The exception classes that carry a user-facing message (``MeshmarkError``)."""
    return (core_module("errors").MeshmarkError,)
