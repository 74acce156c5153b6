"""The mode table: every pair is either a transition or a refusal that changes nothing."""

from __future__ import annotations

import itertools

import pytest

from roverd.loop.modes import TRANSITIONS, Event, ModeMachine
from roverd.messages import Mode


def machine_in(mode: Mode) -> ModeMachine:
    m = ModeMachine()
    m.mode = mode
    return m


def test_arm_drive_hold_disarm() -> None:
    m = ModeMachine()
    assert not m.handle(Event.AUTO).accepted
    assert m.handle(Event.ARM).mode is Mode.HOLD
    assert m.handle(Event.AUTO).mode is Mode.AUTO
    assert m.handle(Event.FAILSAFE, why="command stream stale").mode is Mode.HOLD
    assert "command stream stale" in m.last_transition
    assert m.handle(Event.DISARM).mode is Mode.DISARMED


def test_estop_is_latched_until_reset_and_a_new_arm() -> None:
    m = machine_in(Mode.AUTO)
    assert m.handle(Event.ESTOP).mode is Mode.ESTOP
    for event in (Event.ARM, Event.AUTO, Event.MANUAL, Event.DISARM, Event.HOLD):
        outcome = m.handle(event)
        assert not outcome.accepted and outcome.mode is Mode.ESTOP
        assert "reset" in outcome.reason
    assert m.handle(Event.RESET).mode is Mode.DISARMED
    assert not m.handle(Event.AUTO).accepted  # reset does not arm
    assert m.handle(Event.ARM).mode is Mode.HOLD


def test_guard_failure_refuses_and_changes_nothing() -> None:
    m = ModeMachine()
    outcome = m.handle(Event.ARM, guard_failure="NAV420 not healthy")
    assert not outcome.accepted and outcome.reason == "NAV420 not healthy"
    assert m.mode is Mode.DISARMED


@pytest.mark.parametrize(("mode", "event"), list(itertools.product(Mode, Event)))
def test_every_pair_is_a_transition_or_a_refusal(mode: Mode, event: Event) -> None:
    m = machine_in(mode)
    outcome = m.handle(event)
    if event in TRANSITIONS[mode]:
        assert outcome.accepted and m.mode is TRANSITIONS[mode][event]
    else:
        assert not outcome.accepted and outcome.reason and m.mode is mode


def test_failsafe_never_leaves_estop_or_arms() -> None:
    assert machine_in(Mode.ESTOP).handle(Event.FAILSAFE).mode is Mode.ESTOP
    assert machine_in(Mode.DISARMED).handle(Event.FAILSAFE).mode is Mode.DISARMED
