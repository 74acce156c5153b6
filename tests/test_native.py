"""The compiled controller modules: run only when they are what the source says, and
compute what the source computes, bit for bit."""

from __future__ import annotations

import importlib.machinery
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest

from roverd import native
from tools.dev import build_native

ROOT = Path(__file__).resolve().parent.parent
MODULES = ("roverd.control.alpha", "roverd.control.beta")


def _tree(tmp_path: Path, *, compiled: tuple[str, ...] = MODULES) -> Path:
    """A package tree with ``MODULES`` as source, ``compiled`` of them with a built file."""
    for module in MODULES:
        source = tmp_path.joinpath(*module.split(".")).with_suffix(".py")
        source.parent.mkdir(parents=True, exist_ok=True)
        source.write_text(f"NAME = {module!r}\n")
        if module in compiled:
            suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
            source.with_name(source.stem + suffix).write_bytes(b"\x7fELF")
    return tmp_path


def _write_manifest(root: Path) -> None:
    sources = {m: native.source_hash(m, root) for m in MODULES}
    (root / "roverd" / native.MANIFEST).write_text(json.dumps({"sources": sources}))


def test_the_compiled_modules_run_when_every_source_is_what_was_compiled(
    tmp_path: Path,
) -> None:
    root = _tree(tmp_path)
    _write_manifest(root)
    assert native.why_source({}, root, MODULES) == ""


def test_an_edited_source_runs_as_source_whatever_was_compiled(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    _write_manifest(root)
    (root / "roverd/control/beta.py").write_text("NAME = 'edited'\n")
    why = native.why_source({}, root, MODULES)
    assert "source changed since the build: roverd.control.beta" in why
    assert "alpha" not in why


@pytest.mark.parametrize(
    ("compiled", "manifest", "environ", "reason"),
    [
        ((), False, {}, "not compiled: roverd was imported from"),  # no build ran there
        (MODULES[:1], True, {}, "not compiled: roverd.control.beta"),
        (MODULES, False, {}, "no valid native_manifest.json (FileNotFoundError)"),
        (MODULES, True, {"ROVERD_NATIVE": "0"}, "ROVERD_NATIVE=0"),
    ],
)
def test_the_source_runs_and_says_why(
    tmp_path: Path,
    compiled: tuple[str, ...],
    manifest: bool,
    environ: dict[str, str],
    reason: str,
) -> None:
    root = _tree(tmp_path, compiled=compiled)
    if manifest:
        _write_manifest(root)
    assert native.why_source(environ, root, MODULES).startswith(reason)


def test_a_pure_build_says_why_it_compiled_nothing(tmp_path: Path) -> None:
    root = _tree(tmp_path, compiled=())
    manifest = {"group": native.GROUP, "pure": "no C compiler ('cc' is not on PATH)"}
    (root / "roverd" / native.MANIFEST).write_text(json.dumps(manifest))
    assert native.why_source({}, root, MODULES) == (
        "not compiled: built as pure Python (no C compiler ('cc' is not on PATH))"
    )


def test_a_garbled_manifest_runs_the_source(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    (root / "roverd" / native.MANIFEST).write_text('{"sources": ["not", "a", "map"]}')
    assert native.why_source({}, root, MODULES).startswith("no valid native_manifest.json")


def test_the_build_compiles_the_modules_the_run_time_checks() -> None:
    """The build takes its list from roverd.native; every entry is a source file."""
    assert build_native.COMPILED == native.COMPILED
    assert all((ROOT / p).is_file() for p in build_native.MODULES)
    assert len(build_native.MODULES) == len(set(build_native.MODULES)) == len(native.COMPILED)


def test_the_build_says_why_it_compiles_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROVERD_PURE_PYTHON", "1")
    assert build_native._why_pure() == "ROVERD_PURE_PYTHON is set"
    monkeypatch.setenv("ROVERD_PURE_PYTHON", "0")
    monkeypatch.setattr("shutil.which", lambda _: None)
    assert build_native._why_pure().startswith("no C compiler")


CONTROLLER_RUNS = (
    "from roverd.control import adaptive\n"
    "from tests.controller_trace import FIXTURE, RUNS, config, replay\n"
    "fx = np.load(FIXTURE)\n"
    "for name, overrides, _, events in RUNS:\n"
    "    rec = replay(adaptive.AdaptiveController(config(overrides)),"
    " fx[f'{name}/inputs'], events)\n"
    "    arrays[f'{name}/per_step'] = np.array(rec.per_step)\n"
    "    arrays[f'{name}/sampled'] = np.array(rec.sampled)\n"
    "    arrays[f'{name}/checkpoints'] = np.array(rec.checkpoints)\n"
    "where = adaptive.__file__\n"
)
# the nonlinear plant, the sensor model, the path follower, HOLD and the runner's loop,
# with the adaptive controller: every array of the trace and every float metric
LOCKSTEP_RUN = (
    "import dataclasses\n"
    "from pathlib import Path\n"
    "from roverd.sim import runner\n"
    "from roverd.sim.scenario import load_scenario\n"
    "sc = load_scenario(Path('config/scenarios/rear-steer-stuck.toml'))\n"
    "sc = sc.model_copy(update={'duration_s': 60.0})\n"
    "result = runner.run_scenario(sc, runner.ControllerKind.ADAPTIVE)\n"
    "for f in dataclasses.fields(result.trace):\n"
    "    value = getattr(result.trace, f.name)\n"
    "    if isinstance(value, np.ndarray):\n"
    "        arrays[f.name] = value\n"
    "arrays['metrics'] = np.array([v for k, v in sorted(result.metrics.items())"
    " if isinstance(v, float) and k != 'realtime_factor'])\n"
    "where = runner.__file__\n"
)


def _run_in_subprocess(body: str, out: Path, environ: dict[str, str]) -> str:
    """``body`` (filling ``arrays``) in a fresh interpreter; returns its mode and module."""
    script = (
        "import sys, numpy as np\n"
        "from roverd import native\n"
        "arrays = {}\n"
        f"{body}"
        "np.savez(sys.argv[1], **arrays)\n"
        "print(native.mode(), where)\n"
    )
    env = {**os.environ, **environ}
    done = subprocess.run(
        [sys.executable, "-c", script, str(out)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    return done.stdout.strip()


@pytest.mark.parametrize("body", [CONTROLLER_RUNS, LOCKSTEP_RUN], ids=["controller", "lockstep"])
def test_the_compiled_modules_compute_what_their_source_computes(tmp_path: Path, body: str) -> None:
    """The recorded controller runs, and a lockstep run, by the source and by the build:
    the same bytes, float for float."""
    pure = _run_in_subprocess(body, tmp_path / "pure.npz", {"ROVERD_NATIVE": "0"})
    assert pure.startswith("pure Python: ROVERD_NATIVE=0") and pure.endswith(".py")
    default = _run_in_subprocess(body, tmp_path / "default.npz", {"ROVERD_NATIVE": "1"})
    if not default.startswith("compiled"):
        cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
        if os.environ.get("CI") and shutil.which(cc):
            pytest.fail(f"CI has a C compiler, yet the modules are not compiled: {default}")
        pytest.skip(f"no compiled build to compare: {default}")
    assert not default.endswith(".py")
    with np.load(tmp_path / "pure.npz") as a, np.load(tmp_path / "default.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        assert len(a.files) >= 3
        for key in a.files:
            assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
            assert a[key].size > 0, key
            # bit for bit: signed zeros and NaN payloads included
            assert a[key].tobytes() == b[key].tobytes(), key


def test_compiled_files_of_modules_no_longer_compiled_are_found_and_removed(
    tmp_path: Path,
) -> None:
    """A module that left the list keeps its compiled file in an editable tree: the run
    time routes it to its source and the next build deletes it (also behind a link, as
    roverd/drivers is)."""
    root = _tree(tmp_path)
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    elsewhere = tmp_path / "drivers"
    elsewhere.mkdir()
    (elsewhere / f"codec{suffix}").write_bytes(b"\x7fELF")
    (root / "roverd" / "drivers").symlink_to(elsewhere)
    (root / "roverd" / f"_compiled__mypyc{suffix}").write_bytes(b"\x7fELF")  # the runtime
    strays = native.stray_extensions(root, MODULES[:1])
    assert sorted(strays) == ["roverd.control.beta", "roverd.drivers.codec"]
    assert native.stray_extensions(root, MODULES) == {
        "roverd.drivers.codec": root / "roverd" / "drivers" / f"codec{suffix}"
    }
    removed = build_native.remove_stray_extensions(root, MODULES)
    assert [p.name for p in removed] == [f"codec{suffix}"]
    assert not (elsewhere / f"codec{suffix}").exists()
    assert (root / "roverd/control" / f"beta{suffix}").exists()  # still compiled, kept
    assert native.stray_extensions(root, MODULES) == {}
