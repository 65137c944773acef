"""The compiled plant and ECU modules (mypyc), used only where they match their source.

``setup.py`` compiles the modules of its ``COMPILED`` table with mypyc, one shared
library per package (``plant_sim/_native__mypyc…so`` and a small extension per module
beside its ``.py``), and writes ``<package>/_native.json``: the compiled modules and
the SHA-256 of every project source they were compiled from (their own and the project
modules they import, transitively: mypyc inlines constants and types from those).

A compiled package's ``__init__`` calls ``use_native(__name__, __path__)``. The
package runs its compiled modules only if all of them are there and every recorded
source still hashes as recorded; otherwise, or where ``ABS_HIL_PURE_PYTHON=1``, every
submodule that has both an extension and a ``.py`` is loaded from the ``.py`` (a
finder placed first on ``sys.meta_path``). All or nothing per package: the compiled
modules of one package call each other natively, so a stale ``wheel`` extension
cannot be swapped for its source alone. A stale build says so in one line on stderr
(once a process); a missing one (no compiler, ``ABS_HIL_PURE_PYTHON=1`` at install, another
Python) is the pure-Python install and says nothing. ``native_state()`` tells which.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

__all__ = ["PURE_ENV", "REBUILD", "RECORD_NAME", "is_compiled", "native_state", "package_state", "pure_requested",
           "use_native"]

PURE_ENV = "ABS_HIL_PURE_PYTHON"
"""Set to 1: run the pure-Python source even where compiled modules exist (also skips the build)."""

RECORD_NAME = "_native.json"
"""Written by setup.py into each compiled package, beside the extensions."""

REBUILD = 'pip install -c constraints.txt -e ".[test,lint]"'

_STATES: dict[str, str] = {}
"""package → "compiled" or "pure Python: <why>"."""


def pure_requested() -> bool:
    """``ABS_HIL_PURE_PYTHON`` is set to anything but empty or 0."""
    return os.environ.get(PURE_ENV, "") not in ("", "0")


def _extension_path(directory: str, name: str) -> str | None:
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = os.path.join(directory, name + suffix)
        if os.path.isfile(path):
            return path
    return None


def _module_extension(directory: str, module: str) -> str | None:
    """The extension of ``module`` (package.sub.name) under the package's ``directory``."""
    *subpackages, name = module.split(".")[1:]
    return _extension_path(os.path.join(directory, *subpackages), name)


def file_sha256(path: str) -> str | None:
    try:
        with open(path, "rb") as fh:
            return hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        return None


class _SourceFirst(importlib.abc.MetaPathFinder):
    """Loads ``package.X`` from X.py where an extension X sits beside it, unless X is allowed."""

    def __init__(self, package: str, allowed: frozenset[str]) -> None:
        self.prefix = package + "."
        self.allowed = allowed

    def find_spec(self, fullname: str, path: Sequence[str] | None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        if path is None or not fullname.startswith(self.prefix) or fullname in self.allowed:
            return None
        name = fullname.rpartition(".")[2]
        for entry in path:
            source = os.path.join(entry, name + ".py")
            if os.path.isfile(source):
                if _extension_path(entry, name) is None:
                    return None               # nothing shadows it: the ordinary finders load it
                return importlib.util.spec_from_file_location(fullname, source)
        return None


def _check(package: str, directory: str) -> tuple[str, frozenset[str], str | None]:
    """(state, modules allowed to load compiled, the line to print or None)."""
    record_path = os.path.join(directory, RECORD_NAME)
    shared = _extension_path(directory, "_native__mypyc")
    if pure_requested():
        return f"pure Python ({PURE_ENV}=1)", frozenset(), None
    try:
        with open(record_path, encoding="utf-8") as fh:
            record = json.load(fh)
        if "fallback" in record:
            return f"pure Python (not compiled: {record['fallback']})", frozenset(), None
        modules = frozenset(record["modules"])
        sources: dict[str, str] = record["sources"]
    except FileNotFoundError:
        if shared is None:
            return "pure Python (not compiled)", frozenset(), None
        return ("pure Python (no build record)", frozenset(),
                f"abs-hil: {package} has compiled modules but no {RECORD_NAME}: running {package} from source "
                f"(rebuild: {REBUILD})")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return (f"pure Python (unreadable {RECORD_NAME})", frozenset(),
                f"abs-hil: {record_path}: {exc}: running {package} from source (rebuild: {REBUILD})")
    if shared is None or any(_module_extension(directory, m) is None for m in modules):
        # Built for another Python (other file suffixes), or the extensions were removed.
        return "pure Python (not compiled for this Python)", frozenset(), None
    root = os.path.dirname(directory)
    changed = sorted(rel for rel, digest in sources.items() if file_sha256(os.path.join(root, rel)) != digest)
    if changed:
        more = f" and {len(changed) - 1} more" if len(changed) > 1 else ""
        return (f"pure Python (stale: {changed[0]}{more} changed)", frozenset(),
                f"abs-hil: {changed[0]}{more} changed since {package} was compiled: running {package} from "
                f"source (rebuild: {REBUILD})")
    return "compiled", modules, None


def use_native(package: str, path: Sequence[str]) -> str:
    """Decide, at the import of ``package`` (its ``__path__``), whether its compiled modules
    run; returns the state (also ``package_state``). Call it first thing in the package's
    ``__init__``, before any submodule is imported."""
    if package in _STATES:
        return _STATES[package]
    directory = os.path.abspath(path[0])
    state, allowed, line = _check(package, directory)
    _STATES[package] = state
    if line is not None:
        print(line, file=sys.stderr)
    # Also in the compiled state: an extension left over from an older build, of a module
    # no longer compiled, must not shadow its source. Where there is no extension, the
    # finder leaves every import to the ordinary ones.
    sys.meta_path.insert(0, _SourceFirst(package, allowed))
    return state


def package_state(package: str) -> str | None:
    """"compiled", "pure Python (…)", or None if ``package`` has not been imported."""
    return _STATES.get(package)


def native_state() -> str:
    """One line: the state of each compiled package imported so far."""
    if not _STATES:
        return "no compiled package imported"
    return "; ".join(f"{package}: {state}" for package, state in sorted(_STATES.items()))


def is_compiled(module: ModuleType) -> bool:
    """The module was loaded from an extension (a compiled module), not from its source."""
    origin = getattr(module, "__file__", None) or ""
    return origin.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES))
