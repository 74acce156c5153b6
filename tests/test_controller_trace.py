"""The written-out controller reproduces the trace recorded from its general form.

Tolerance: relative 1e-9 (absolute 1e-12 for values near zero). The written-out
steps keep the order of operations, so the replay is bit for bit, with one
exception: the heading reference's transition matrix for a ``dt`` other than
the first one seen is in closed form, where the general form takes a series
``expm`` (the two agree to 1e-12, tests/test_reference_transition.py; the
first ``dt`` keeps the series). In the trace's stretches of jittering
``dt`` that difference in the last bits of a matrix moved the replay's
values by at most 5e-12 relative (the integrators and the learning carry it
along). The margin above
that is for another machine with the same code: libm's ``exp``, ``tanh`` and
``remainder`` are not correctly rounded everywhere, and from Python 3.12 on
``sum()`` of floats is compensated (Neumaier), so a dot product or a norm
can differ in its last bit. A changed sign, gain or term moves the outputs
by far more than 1e-9 within a few steps (checked by flipping terms by hand,
and below by the adaptation's sign).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from roverd.control.adaptive import AdaptiveController

from .controller_trace import FIXTURE, RUNS, Recorder, config, replay

RTOL = 1e-9
ATOL = 1e-12


@pytest.fixture(scope="module")
def fixture() -> Any:
    return np.load(FIXTURE)


def _mismatches(fx: Any, name: str, rec: Recorder) -> list[str]:
    """What in ``rec`` differs from the fixture's run ``name`` beyond the tolerance."""
    out = []
    texts = list(fx[f"{name}/texts"])
    per_step = fx[f"{name}/per_step"]
    got = np.array(rec.per_step)
    floats = slice(0, 6)  # four outputs, throttle and steering commands
    if not np.allclose(got[:, floats], per_step[:, floats], rtol=RTOL, atol=ATOL):
        bad = np.flatnonzero(
            ~np.isclose(got[:, floats], per_step[:, floats], rtol=RTOL, atol=ATOL).all(axis=1)
        )
        out.append(f"outputs differ from step {bad[0]} on ({len(bad)} steps)")
    if not np.array_equal(got[:, 6], per_step[:, 6]):
        out.append(f"flags differ at step {np.flatnonzero(got[:, 6] != per_step[:, 6])[0]}")
    want_text = [[texts[int(i)] for i in row] for row in per_step[:, 7:]]
    got_text = [[rec.texts[int(i)] for i in row] for row in got[:, 7:]]
    if want_text != got_text:
        k = next(i for i, (a, b) in enumerate(zip(want_text, got_text, strict=True)) if a != b)
        out.append(f"active/fallback texts differ at step {k}: {got_text[k]} != {want_text[k]}")
    for part in ("sampled", "checkpoints"):
        want = fx[f"{name}/{part}"]
        have = np.array(getattr(rec, part))
        if not np.allclose(have, want, rtol=RTOL, atol=ATOL):
            out.append(f"{part} differ")
    return out


@pytest.mark.parametrize("run", RUNS, ids=[r[0] for r in RUNS])
def test_the_controller_reproduces_the_recorded_trace(fixture: Any, run: Any) -> None:
    name, overrides, _, events = run
    rec = replay(AdaptiveController(config(overrides)), fixture[f"{name}/inputs"], events)
    assert _mismatches(fixture, name, rec) == []


def test_a_flipped_adaptation_sign_does_not_reproduce_the_trace(fixture: Any) -> None:
    name, overrides, _, events = RUNS[0]
    ctrl = AdaptiveController(config(overrides), adaptation_sign=-1.0)
    rec = replay(ctrl, fixture[f"{name}/inputs"], events)
    assert any("outputs differ" in m for m in _mismatches(fixture, name, rec))


def test_the_fixture_exercises_what_it_claims(fixture: Any) -> None:
    """Saturation, learning, the fall-backs, a non-finite input: all in the trace."""
    for name, *_ in RUNS:
        flags = fixture[f"{name}/per_step"][:, 6].astype(int)
        for bit in range(4):  # throttle/steer saturated, adapting speed/yaw
            assert ((flags >> bit) & 1).sum() > 50, (name, bit)
    assert "fixed" in list(fixture["fixed-fallback/texts"])
    assert "baseline" in list(fixture["baseline-fallback/texts"])
    assert "non-finite input or bad dt" in list(fixture["fixed-fallback/texts"])
