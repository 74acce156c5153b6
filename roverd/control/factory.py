"""Which controller to build: the adaptive one, the same with adaptation off, or the baseline."""

from __future__ import annotations

from enum import StrEnum
from typing import Protocol

from roverd.control.adaptive import AdaptiveController
from roverd.control.baseline import BaselineController
from roverd.control.params import ControllerConfig
from roverd.control.types import Command, StepResult, VehicleState


class ControllerKind(StrEnum):
    ADAPTIVE = "adaptive"
    FIXED = "fixed"
    BASELINE = "baseline"


class Controller(Protocol):
    def step(self, state: VehicleState, command: Command, dt_s: float) -> StepResult: ...


def make_controller(kind: ControllerKind, cfg: ControllerConfig) -> Controller:
    if kind is ControllerKind.BASELINE:
        return BaselineController(cfg)
    if kind is ControllerKind.FIXED:
        cfg = cfg.model_copy(
            update={"adaptation": cfg.adaptation.model_copy(update={"enabled": False})}
        )
    return AdaptiveController(cfg)
