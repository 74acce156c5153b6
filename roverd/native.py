"""Whether the compiled (mypyc) controller modules run, or their Python source.

The build (``tools/dev/build_native.py``) compiles :data:`COMPILED` next to their
source and records each source's hash in ``native_manifest.json``. Python
would import a compiled module in preference to its source even after the
source changed, so :func:`install` (run by ``roverd/__init__.py``, before any
of them is imported) checks the hashes first: if any source is not what was
compiled, or ``ROVERD_NATIVE=0`` is set, every one of them is imported from
source. All or none, because compiled modules call each other's classes
directly and cannot be mixed with their Python twins.

:func:`mode` says which ran, and why: the daemon logs it at start-up and the
benchmarks print it beside their figures.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from pathlib import Path
from types import ModuleType

__all__ = [
    "COMPILED",
    "MANIFEST",
    "install",
    "mode",
    "source_hash",
    "stray_extensions",
    "why_source",
]

COMPILED = (
    "roverd.control.mathutil",
    "roverd.control.rbf",
    "roverd.control.delay",
    "roverd.control.estimator",
    "roverd.control.reference",
    "roverd.control.allocation",
    "roverd.control.inversion",
    "roverd.control.baseline",
    "roverd.control.adaptive",
    "roverd.loop.hold",
    "roverd.control.grip",
    "roverd.control.guidance",
    "roverd.sim.ackermann",
    "roverd.sim.plants",
    "roverd.sim.simplant",
    "roverd.sim.sensors",
    "roverd.sim.runner",
)

_ROOT = Path(__file__).resolve().parent.parent  # the directory that holds roverd/
MANIFEST = "native_manifest.json"  # in roverd/
GROUP = "roverd._compiled"  # mypyc's group name (tools/dev/build_native.py builds it)
RUNTIME = f"{GROUP}__mypyc"  # the group's shared runtime: a compiled file, not a module's twin
_decided = {"mode": "pure Python: install() not run"}


def _source(module: str, root: Path = _ROOT) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def _is_compiled(module: str, root: Path) -> bool:
    stem = _source(module, root).with_suffix("")
    return any(
        stem.with_name(stem.name + suffix).exists()
        for suffix in importlib.machinery.EXTENSION_SUFFIXES
    )


def source_hash(module: str, root: Path = _ROOT) -> str:
    """What the manifest records of a module's source: the build writes, the check compares."""
    return hashlib.sha256(_source(module, root).read_bytes()).hexdigest()


def why_source(
    environ: dict[str, str], root: Path = _ROOT, modules: Sequence[str] = COMPILED
) -> str:
    """Empty when the compiled ``modules`` under ``root`` may run; else why their source runs."""
    if environ.get("ROVERD_NATIVE", "") == "0":
        return "ROVERD_NATIVE=0"
    missing = [m for m in modules if not _is_compiled(m, root)]
    if len(missing) == len(modules):
        return _why_none_compiled(root)
    if missing:
        return f"not compiled: {', '.join(missing)}"
    try:
        recorded = json.loads((root / "roverd" / MANIFEST).read_text())["sources"]
        stale = [m for m in modules if recorded.get(m) != source_hash(m, root)]
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"no valid {MANIFEST} ({exc.__class__.__name__})"
    if stale:
        return f"source changed since the build: {', '.join(stale)} (pip install -e . again)"
    return ""


def _why_none_compiled(root: Path) -> str:
    """A build that chose pure Python says why in the manifest; no manifest means no build
    ran in this tree (its source was imported as it is, e.g. by ``python -m`` in a clone)."""
    try:
        why_pure = json.loads((root / "roverd" / MANIFEST).read_text()).get("pure", "")
    except (OSError, ValueError, AttributeError):
        why_pure = ""
    if why_pure:
        return f"not compiled: built as pure Python ({why_pure})"
    return (
        f"not compiled: roverd was imported from {root}, where no build has run "
        "(pip install -e . there compiles it)"
    )


def stray_extensions(root: Path = _ROOT, compiled: Sequence[str] = COMPILED) -> dict[str, Path]:
    """Compiled files under ``root/roverd`` of modules that are not (or no longer) in
    ``compiled``, by module name: an editable build leaves them when a module leaves the
    list, and Python would import one in preference to its source."""
    # the longest suffix first: ".so" alone is one of them and ends every other
    suffixes = sorted(importlib.machinery.EXTENSION_SUFFIXES, key=len, reverse=True)
    strays: dict[str, Path] = {}
    # followlinks: roverd/drivers and roverd/tools are links to the top-level directories
    for folder, _, names in os.walk(root / "roverd", followlinks=True):
        package = Path(folder).relative_to(root).parts
        for name in sorted(names):
            suffix = next((s for s in suffixes if name.endswith(s)), None)
            if suffix is None:
                continue
            module = ".".join((*package, name[: -len(suffix)]))
            if module not in compiled and module != RUNTIME:
                strays[module] = Path(folder) / name
    return strays


class _SourceFinder:
    """Finds the listed modules as their ``.py`` source, ahead of the compiled files."""

    def __init__(self, modules: Sequence[str]) -> None:
        self._modules = frozenset(modules)

    def find_spec(
        self, fullname: str, path: Sequence[str] | None = None, target: ModuleType | None = None
    ) -> ModuleSpec | None:
        if fullname not in self._modules:
            return None
        return importlib.util.spec_from_file_location(fullname, _source(fullname))


def install(environ: dict[str, str] | None = None) -> str:
    """Decide once, before the first import of a compiled module; returns :func:`mode`."""
    if any(m in sys.modules for m in COMPILED):
        return mode()  # decided already (or imported before roverd, which cannot happen)
    why = why_source(dict(os.environ) if environ is None else environ)
    strays = sorted(stray_extensions())
    if why:
        sys.meta_path.insert(0, _SourceFinder((*COMPILED, *strays)))
        _decided["mode"] = f"pure Python: {why}"
    else:
        if strays:
            sys.meta_path.insert(0, _SourceFinder(strays))
        _decided["mode"] = "compiled (mypyc)"
    if strays:
        _decided["mode"] += f"; stale compiled files ignored: {', '.join(strays)}"
    return mode()


def mode() -> str:
    """``compiled (mypyc)``, or ``pure Python: <why>``."""
    return _decided["mode"]
