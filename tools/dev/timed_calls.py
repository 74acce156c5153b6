"""Methods of the processes a benchmark starts, timed in place with ``perf_counter_ns``.

    with timed_calls(parts, gate=Timed("whole tick", "roverd.loop.rover", "Rover", "tick")) as out:
        ...  # start the daemon, run it, stop it
        rows = daemon_rows(out)  # {part name: [ns a call, ...]}

A ``sitecustomize`` on the children's ``PYTHONPATH`` calls :func:`install_from_environment`,
which wraps each named method of each class (the daemon's code is not changed; a wrapper
adds about a microsecond, cold) and, at the process's exit, writes the calls' times as
JSON into the directory, one file a process that timed anything. Every Python process
started inside imports it (the HIL too): :func:`daemon_rows` takes the one that timed
the most calls. Used by ``tick_sections`` and ``bench_recorder --parts``.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

ENV_DIR = "ROVERD_TIMED_CALLS_DIR"
SPEC_FILE = "spec.json"
# tools/dev is not installed: the child finds it in this checkout, after its own packages
CHECKOUT = Path(__file__).resolve().parents[2]
SITECUSTOMIZE = f"""\
# written by tools.dev.timed_calls: methods of this process timed in place
import sys

sys.path.append({str(CHECKOUT)!r})
from tools.dev.timed_calls import install_from_environment

install_from_environment()
"""


@dataclass(frozen=True)
class Timed:
    """``module.cls.method``, timed under ``name``; with ``first_arg``, only the calls whose
    first argument after ``self`` is that (``FlightRecorder.log`` of ``"/tick"``)."""

    name: str
    module: str
    cls: str
    method: str
    first_arg: str | None = None


@contextlib.contextmanager
def sitecustomize_for_children(
    text: str, prefix: str, dir_env: str | None = None
) -> Iterator[Path]:
    """Python processes started inside import ``text`` as their ``sitecustomize`` (from a
    temporary directory put first on ``PYTHONPATH``; with ``dir_env``, that variable names
    the directory). The environment is put back afterwards. Yields the directory."""
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        Path(tmp, "sitecustomize.py").write_text(text)
        keys = ["PYTHONPATH"] + ([dir_env] if dir_env else [])
        old = {k: os.environ.get(k) for k in keys}
        if dir_env:
            os.environ[dir_env] = tmp
        os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [tmp, old["PYTHONPATH"]]))
        try:
            yield Path(tmp)
        finally:
            for key, value in old.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@contextlib.contextmanager
def timed_calls(parts: Sequence[Timed], gate: Timed | None = None) -> Iterator[Path]:
    """Child processes started inside time ``parts``; with a ``gate``, that method is timed
    too and the parts only while it runs. Yields the directory the times are written to."""
    with sitecustomize_for_children(SITECUSTOMIZE, "roverd-timed-", ENV_DIR) as out:
        spec = {"parts": [asdict(p) for p in parts], "gate": asdict(gate) if gate else None}
        (out / SPEC_FILE).write_text(json.dumps(spec))
        yield out


def daemon_rows(out: Path) -> dict[str, list[int]] | None:
    """The times of the process that timed the most calls (None: no process timed any)."""
    found = [json.loads(p.read_text()) for p in sorted(out.glob("calls-*.json"))]
    if not found:
        return None
    rows: dict[str, list[int]] = max(found, key=lambda r: sum(len(v) for v in r.values()))
    return rows


def install_from_environment() -> None:
    """In the child (from the ``sitecustomize``): wrap what the spec names, dump at exit."""
    directory = os.environ.get(ENV_DIR)
    if not directory:
        return
    try:
        spec = json.loads(Path(directory, SPEC_FILE).read_text())
        gate = Timed(**spec["gate"]) if spec["gate"] else None
        rows = install([Timed(**p) for p in spec["parts"]], gate)
    except Exception as err:  # the benchmark then says nothing was timed
        print(f"timed_calls: not installed: {err!r}", file=sys.stderr)
        return
    atexit.register(_dump, Path(directory), rows)


def install(parts: Sequence[Timed], gate: Timed | None = None) -> dict[str, list[int]]:
    """Wrap each part's method (and the gate's); the lists the wrappers append to."""
    rows: dict[str, list[int]] = {p.name: [] for p in parts}
    open_gate = [gate is None]
    for part in parts:
        _wrap(part, _timer(rows[part.name], part.first_arg, open_gate))
    if gate is not None:
        rows[gate.name] = []
        _wrap(gate, _gate_timer(rows[gate.name], open_gate))
    return rows


def _wrap(part: Timed, make: Callable[[Callable[..., Any]], Callable[..., Any]]) -> None:
    klass = getattr(importlib.import_module(part.module), part.cls)
    setattr(klass, part.method, make(getattr(klass, part.method)))


def _timer(
    times: list[int], first_arg: str | None, open_gate: list[bool]
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    clock = time.perf_counter_ns

    def make(fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if not open_gate[0] or (first_arg is not None and args[1:2] != (first_arg,)):
                return fn(*args, **kwargs)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                times.append(clock() - t0)

        return wrapper

    return make


def _gate_timer(
    times: list[int], open_gate: list[bool]
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    clock = time.perf_counter_ns

    def make(fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            open_gate[0] = True
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                times.append(clock() - t0)
                open_gate[0] = False

        return wrapper

    return make


def _dump(directory: Path, rows: dict[str, list[int]]) -> None:
    if any(rows.values()):
        (directory / f"calls-{os.getpid()}.json").write_text(json.dumps(rows))
