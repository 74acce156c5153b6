"""PEP 517 build backend: setuptools, with the controller's and simulator's hot modules
compiled by mypyc.

Why compiled: on a 2 GHz 2-vCPU machine CPython spends about 50 us on one adaptive
controller step and 100 us on one lockstep simulator tick, all of it interpreter
overhead on a few hundred float operations (the arithmetic is hand-inlined already).
mypyc turns the same typed source into C with unboxed floats and direct attribute
access; nothing is rewritten, and the source stays what runs when the build is
absent or out of date (:mod:`roverd.native` decides at import).

Why a backend and not a ``setup.py``: the project's top-level layout is fixed. This
wraps ``setuptools.build_meta``; with no ``setup.py`` it runs ``from setuptools import
setup; setup()``, so the one addition is ``ext_modules`` handed to that ``setup``.

Pure Python instead (the same package, slower): no C compiler on the machine, or
``ROVERD_PURE_PYTHON=1`` in the build's environment. A compiler that is present but
fails stops the build with its error rather than hiding it.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import sys
import sysconfig
from pathlib import Path
from types import ModuleType
from typing import Any

import setuptools
from mypyc.build import mypycify  # mypy is a build requirement
from setuptools import build_meta as _setuptools


def _load_native() -> ModuleType:
    """``roverd/native.py`` by its path (standard library only): the build environment
    has no ``roverd`` on its path, and the list and the hash are the run-time check's."""
    path = Path(__file__).resolve().parents[2] / "roverd" / "native.py"
    spec = importlib.util.spec_from_file_location("_roverd_native_for_build", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_native = _load_native()
# what is compiled: the modules whose functions run every controller step or simulator
# tick, and that are pure computation (no threads, no I/O, no ctypes)
COMPILED: tuple[str, ...] = _native.COMPILED
MODULES = tuple(module.replace(".", "/") + ".py" for module in COMPILED)
MANIFEST = Path("roverd/native_manifest.json")
CACHE = "build/mypyc-cache"
GROUP: str = _native.GROUP  # its shared runtime, roverd/_compiled__mypyc, is in the package


def _compiler_missing() -> str:
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return "" if shutil.which(cc) else f"no C compiler ({cc!r} is not on PATH)"


def _why_pure() -> str:
    if os.environ.get("ROVERD_PURE_PYTHON", "") not in ("", "0"):
        return "ROVERD_PURE_PYTHON is set"
    return _compiler_missing()


def _write_manifest() -> None:
    """The source hash each compiled module was built from: roverd.native compares."""
    sources = {module: _native.source_hash(module) for module in COMPILED}
    MANIFEST.write_text(json.dumps({"group": GROUP, "sources": sources}, indent=1) + "\n")


def remove_stray_extensions(
    root: Path = Path("."), compiled: tuple[str, ...] = COMPILED
) -> list[Path]:
    """Delete the compiled files an earlier build left of modules no longer compiled
    (an editable build compiles in place; Python would import them before the source)."""
    strays = list(_native.stray_extensions(root.resolve(), compiled).values())
    for path in strays:
        print(f"roverd: removing {path} (no longer compiled)", file=sys.stderr)
        path.unlink()
    return strays


def _native_setup(original: Any) -> Any:
    def setup(**attrs: Any) -> Any:
        remove_stray_extensions()
        why = _why_pure()
        if why:
            print(f"roverd: building pure Python ({why})", file=sys.stderr)
            # says why, so that roverd.native can tell a pure build from no build at all
            MANIFEST.write_text(json.dumps({"group": GROUP, "pure": why}, indent=1) + "\n")
            return original(**attrs)
        # the manifest goes in before setup() collects the package's data, and comes
        # out again if anything fails: a build that failed must not vouch for the
        # compiled files an earlier build left
        _write_manifest()
        try:
            # the project's mypy settings (strict, the pydantic plugin) are what the
            # modules are type-checked with before they are compiled; a cache of the
            # build's own, not the .mypy_cache of mypy runs in another environment
            extensions = mypycify(
                ["--config-file", "pyproject.toml", "--cache-dir", CACHE, *MODULES],
                opt_level="3",
                group_name=GROUP,
            )
            return original(ext_modules=extensions, **attrs)
        except BaseException:
            MANIFEST.unlink(missing_ok=True)
            raise

    return setup


def _with_native(hook: Any) -> Any:
    def run(*args: Any, **kwargs: Any) -> Any:
        original = setuptools.setup
        setuptools.setup = _native_setup(original)
        try:
            return hook(*args, **kwargs)
        finally:
            setuptools.setup = original

    return run


# the PEP 517/660 hooks: setuptools' own, the builds with the compiled modules
get_requires_for_build_wheel = _setuptools.get_requires_for_build_wheel
get_requires_for_build_editable = _setuptools.get_requires_for_build_editable
get_requires_for_build_sdist = _setuptools.get_requires_for_build_sdist
prepare_metadata_for_build_wheel = _setuptools.prepare_metadata_for_build_wheel
prepare_metadata_for_build_editable = _setuptools.prepare_metadata_for_build_editable
build_sdist = _setuptools.build_sdist
build_wheel = _with_native(_setuptools.build_wheel)
build_editable = _with_native(_setuptools.build_editable)
