"""The policy interface shared by the VLM and the baselines (docs/ARCHITECTURE.md, "Policies").

A policy takes a new decision every ``decision_period`` env steps and holds that action in
between; the controller still runs every step so the held action's command respects the
acceleration limits from the robot's current velocity.
"""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from policy.actions import STOP, Action
from policy.answer import ANSWER_PARTS
from policy.controller import ActionController, RobotLimits


@dataclass
class PolicyOutput:
    """What a policy returns every env step."""

    command: np.ndarray  # (2,) float32 (v, omega) for env.step
    action: Action
    text: str  # full text the policy produced (baselines write their action phrase)
    parts: dict[str, str]  # perception, prediction, reasoning, final_action, explanation
    invalid: bool  # the answer could not be parsed, stop was used
    decided: bool  # a new decision was taken this step (else the last one is held)
    decision_time_s: float
    prompt: str | None = None
    image: np.ndarray | None = None  # the image the policy looked at (colour-boxed for the VLM)
    reason: dict[str, Any] | None = None  # why the action was chosen (the oracle: Decision.reason)


@dataclass
class Decision:
    """One decision of a policy; ``command`` overrides the controller (e.g. the social-force robot)."""

    action: Action
    text: str
    parts: dict[str, str] = field(default_factory=dict)
    invalid: bool = False
    prompt: str | None = None
    image: np.ndarray | None = None
    command: np.ndarray | None = None
    # Why: {"kind": "pedestrian" | "wall" | "clear", "id": track id or None, "relation": a code of
    # labeler.vocab.RELATIONS or None}; the dataset builds its explanation from it. None: not known.
    reason: dict[str, Any] | None = None


class Policy(ABC):
    """Base class: decision period, held action, controller. Subclasses implement :meth:`decide`."""

    name: str = "policy"

    def __init__(self, decision_period: int = 1, limits: RobotLimits | Mapping[str, Any] | None = None) -> None:
        if int(decision_period) < 1:
            raise ValueError(f"decision_period must be >= 1 env step, got {decision_period}")
        if isinstance(limits, Mapping):
            limits = RobotLimits.from_mapping(limits)
        self.decision_period = int(decision_period)
        # None: the defaults, updated from info["robot"] at each episode's first step where it has limits.
        self._limits_from_info = limits is None
        self.limits = limits or RobotLimits()
        self.controller = ActionController(self.limits)
        self._steps = 0
        self._held: Decision | None = None

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: forget the held action."""
        self._steps = 0
        self._held = None

    @abstractmethod
    def decide(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Decision:
        """Take a new decision from the current observation and ``info``."""

    def act(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> PolicyOutput:
        """Called every env step: decides every ``decision_period`` steps, else holds."""
        if self._steps == 0 and self._limits_from_info and isinstance(info.get("robot"), Mapping):
            self.limits = RobotLimits.from_robot_info(info["robot"], self.limits)
            self.controller = ActionController(self.limits)
        decided = self._held is None or self._steps % self.decision_period == 0
        elapsed = 0.0
        if decided:
            start = time.perf_counter()
            self._held = self.decide(observation, info)
            elapsed = time.perf_counter() - start
        self._steps += 1
        held = self._held
        assert held is not None
        return PolicyOutput(
            command=self._command(held, observation, info),
            action=held.action,
            text=held.text,
            parts=dict(held.parts),
            invalid=held.invalid,
            decided=decided,
            decision_time_s=elapsed,
            prompt=held.prompt,
            image=held.image,
            reason=None if held.reason is None else dict(held.reason),
        )

    def _command(self, decision: Decision, observation: Mapping[str, Any], info: Mapping[str, Any]) -> np.ndarray:
        if decision.command is not None:
            v, omega = self.limits.clip(float(decision.command[0]), float(decision.command[1]))
            return np.array([v, omega], dtype=np.float32)
        current = observation.get("velocity") if isinstance(observation, Mapping) else None
        return self.controller.command(decision.action, current=current, dt=info.get("dt"))


def baseline_decision(action: Action, command: np.ndarray | None = None,
                      reason: dict[str, Any] | None = None) -> Decision:
    """A baseline's decision: its text is the action phrase, its final action part too."""
    return Decision(action=action, text=action.phrase(), parts={"final_action": action.phrase()}, command=command,
                    reason=reason)


__all__ = ["ANSWER_PARTS", "STOP", "Decision", "Policy", "PolicyOutput", "baseline_decision"]
