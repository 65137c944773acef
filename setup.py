"""The build's one hook beside pyproject.toml (which holds the metadata): the hot modules
of the plant and the ECU compiled with mypyc, optionally (docs/speed.md).

``COMPILED`` is the one list of compiled modules, a group (one shared library,
``<package>/_native__mypyc``) per package; a new module joins by adding its path.
The compile is optional and safe:

- no C compiler or no Python headers, ``ABS_HIL_PURE_PYTHON=1``, or any failure of
  mypyc or the compiler: the pure-Python modules are installed, with one line saying so
  (pip shows it with -v; ``python -c "import plant_sim, ecu; from abs_common.compiled
  import native_state; print(native_state())"`` tells what an install runs);
- a built package gets ``<package>/_native.json``, the SHA-256 of each source it was
  compiled from, which ``abs_common.compiled`` checks at import: a compiled module
  whose source has changed since is never run (the source is);
- the C is compiled with ``-ffp-contract=off``, so no compiler fuses a·b + c into one
  rounding (x86-64 has no FMA by default; aarch64 GCC would): the compiled plant and
  controller round exactly as the interpreter does, bit for bit.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import sys
import sysconfig
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
from abs_common.compiled import PURE_ENV, RECORD_NAME, file_sha256, pure_requested  # noqa: E402 (stdlib only)

COMPILED: dict[str, tuple[str, ...]] = {
    "plant_sim": ("plant_sim/config.py", "plant_sim/history.py", "plant_sim/hydraulics.py", "plant_sim/wheel.py",
                  "plant_sim/model.py"),
    "ecu": ("ecu/base.py", "ecu/filters.py", "ecu/history.py", "ecu/ndo.py", "ecu/slip_estimator.py",
            "ecu/plausibility.py", "ecu/core.py"),
}
"""package → its compiled modules (paths from the repository root), each package one
group: its modules call each other natively, and ``abs_common.compiled`` runs a group
whole or not at all. A module can join if mypyc compiles it and the traces stay the
same bits (tests/test_compiled.py). What mypyc cannot compile: a dataclass on an
interpreted base such as ``abs_common.params.Params`` (mypyc/mypyc#827, #1061; made
non-native it turns ClassVars into fields, #1207), so the parameter dataclasses of the
compiled ECU modules live apart (ecu/ndo_params.py, ecu/slip_estimator_params.py)."""

# mypy's settings for the compile only (the lint's strict ones stay in pyproject.toml):
# mypyc needs types, not strictness, and must not fail on a finding a lint would report.
MYPY_CONFIG = """\
[mypy]
ignore_missing_imports = True
warn_unused_configs = False
cache_dir = {cache}
"""


def _say(line: str) -> None:
    print(f"abs-hil build: {line}", file=sys.stderr, flush=True)


def _module_name(path: str) -> str:
    return path.removesuffix(".py").replace("/", ".")


def _project_file(module: str) -> Path | None:
    base = ROOT.joinpath(*module.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imports(path: Path, module: str) -> set[str]:
    """The modules ``path`` (module ``module``) imports anywhere in it, absolute names,
    with their parent packages (importing a.b runs a/__init__.py)."""
    package = module.split(".")[:-1] if path.name != "__init__.py" else module.split(".")
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            names.add(target)
            names.update(f"{target}.{alias.name}" for alias in node.names)   # from pkg import submodule
    out = set()
    for name in names:
        parts = name.split(".")
        out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return out


def project_sources(paths: tuple[str, ...]) -> list[str]:
    """The compiled modules and every project module they import, transitively: what
    mypyc read to compile them (it inlines constants and types from imports)."""
    seen: dict[str, Path] = {}
    todo = [_module_name(p) for p in paths]
    while todo:
        module = todo.pop()
        if module in seen:
            continue
        path = _project_file(module)
        if path is None:
            continue                        # not ours (the standard library, numpy, …)
        seen[module] = path
        if path.name != "__init__.py":
            # A package's __init__ counts itself, not what it imports (the packages' own
            # __init__ runs the import guard, abs_common.compiled, which no compiled code uses).
            todo.extend(_imports(path, module))
    return sorted(p.relative_to(ROOT).as_posix() for p in seen.values())


def _compiler_missing() -> str | None:
    """Why no C extension can be built here, or None."""
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()
    if not cc or shutil.which(cc[0]) is None:
        return f"no C compiler ({cc[0] if cc else 'CC unset'} not found)"
    include = sysconfig.get_paths()["include"]
    if not os.path.isfile(os.path.join(include, "Python.h")):
        return f"no Python headers ({include}/Python.h not found)"
    return None


def _mypyc_extensions(build_temp: str) -> list[Extension]:
    from mypyc.build import mypycify

    target = os.path.join(build_temp, "mypyc")
    os.makedirs(target, exist_ok=True)
    config = os.path.join(target, "mypy.ini")
    with open(config, "w", encoding="utf-8") as fh:
        fh.write(MYPY_CONFIG.format(cache=os.path.join(target, "mypy_cache")))
    files = [path for paths in COMPILED.values() for path in paths]
    groups = [(list(paths), f"{package}._native") for package, paths in COMPILED.items()]
    extensions = mypycify(["--config-file", config, *files], opt_level="3", separate=groups, target_dir=target)
    for ext in extensions:
        ext.extra_compile_args = [*ext.extra_compile_args, "-ffp-contract=off"]
    return extensions


def _clean(base: Path, keep: set[str]) -> None:
    """Remove the build records and every extension but ``keep`` (paths relative to ``base``)
    from the compiled packages under ``base`` (the source tree, or the build tree a wheel
    is made of): no product of an older build survives a build that does not make it."""
    suffixes = (".so", ".pyd")
    directories = {base / package for package in COMPILED}
    directories.update(record.parent for record in base.glob(f"*/{RECORD_NAME}"))
    for directory in directories:
        if not directory.is_dir():
            continue
        (directory / RECORD_NAME).unlink(missing_ok=True)
        for path in directory.rglob("*"):
            if path.name.endswith(suffixes) and path.relative_to(base).as_posix() not in keep:
                path.unlink()


class BuildNative(build_ext):
    """build_ext that compiles COMPILED with mypyc where it can, else builds nothing."""

    def finalize_options(self) -> None:
        self.distribution.ext_modules = []
        reason = "skipped (ABS_HIL_PURE_PYTHON=1)" if pure_requested() else _compiler_missing()
        if reason is None:
            try:
                # mypycify writes the C now (mypy's analysis, ~10-20 s); the compiler runs in run().
                self.distribution.ext_modules = _mypyc_extensions(self.build_temp or os.path.join("build", "temp"))
            except (Exception, SystemExit) as exc:   # mypyc exits on a type error; Ctrl-C stops the build
                reason = f"mypyc failed ({type(exc).__name__}: {exc})"
        self._pure_reason = reason
        super().finalize_options()

    def _clean_all(self, keep: set[str]) -> None:
        _clean(Path(self.build_lib), keep)
        if self.inplace:
            _clean(ROOT, keep)

    def run(self) -> None:
        # What this build makes stays (the compiler skips what is up to date); the rest goes.
        self._clean_all({self.get_ext_filename(self.get_ext_fullname(ext.name)).replace(os.sep, "/")
                         for ext in self.extensions} if self._pure_reason is None else set())
        if self._pure_reason is None:
            try:
                super().run()
            except (Exception, SystemExit) as exc:    # the compiler failed; Ctrl-C stops the build
                self._pure_reason = f"the C build failed ({type(exc).__name__}: {exc})"
                self.extensions = []
                self._clean_all(set())
        if self._pure_reason is not None:
            _say(f"{self._pure_reason}: installing the pure-Python modules (docs/speed.md)")
        else:
            _say(f"compiled with mypyc: {', '.join(f'{p} ({len(m)} modules)' for p, m in COMPILED.items())}")
        self._write_records(self._pure_reason)

    def _write_records(self, fallback: str | None) -> None:
        """<package>/_native.json in the build tree (for a wheel) and, in place, beside the
        sources: the compiled modules and their sources' hashes, or why nothing was compiled."""
        for package, paths in COMPILED.items():
            record: dict[str, object] = {
                "package": package,
                "note": f"written by setup.py; abs_common.compiled reads it ({PURE_ENV}=1 ignores the build)",
            }
            if fallback is not None:
                record["fallback"] = fallback
            else:
                import mypy.version

                record.update({
                    "modules": [_module_name(p) for p in paths],
                    "sources": {rel: file_sha256(str(ROOT / rel)) for rel in project_sources(paths)},
                    "mypy": mypy.version.__version__,
                    "ext_suffix": sysconfig.get_config_var("EXT_SUFFIX"),
                })
            text = json.dumps(record, indent=1, sort_keys=True) + "\n"
            targets = [Path(self.build_lib) / package / RECORD_NAME]
            if self.inplace:
                targets.append(ROOT / package / RECORD_NAME)
            for target in targets:
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(text, encoding="utf-8")


# A stand-in until BuildNative.finalize_options puts the real extensions (or none) in its
# place: with no ext_modules at all, setuptools would not run build_ext.
setup(ext_modules=[Extension("plant_sim._native__mypyc", sources=[])], cmdclass={"build_ext": BuildNative})
