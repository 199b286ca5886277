"""Fast-slow control, ``hybrid:<slow policy>``: a slow policy's intent, tracked every step by a
fast local planner, under a safety shield (docs/LATENCY.md, "Fast-slow control").

- **Slow.** Any policy (``vlm:DIR``, ``openai:MODEL@URL``, ``oracle`` ...) decides on its own
  clock, and under a latency model (autospatial_sim/rollout.py) its answers arrive late. An
  answer becomes an :class:`Intent`: the side to pass on and how far, read from its vocabulary
  action against the goal-seeking heading of the frame it saw (a heading one or two places left
  of the goal's: pass on the left, one or two places; the goal's own: straight on), and its
  speed. A side stays meaningful after the robot has turned, where a raw heading would not.
- **Fast.** Every step, the oracle's sampling planner (:class:`~policy.baselines.oracle.OraclePolicy`:
  the 15 actions rolled out against constant-velocity people and the walls, gestures obeyed)
  picks its action with one more cost term for straying from the intent: with ``track="side"``
  (the default) each place an action lies on the other side of the goal-seeking heading of now
  than the intent's side, and each speed step above the intent's; with ``track="action"`` each
  place between the action and the intended one (the intent's offset applied to the goal-seeking
  heading of now, at its speed). A side asks the planner for no more than what stays true of a
  stale answer. The term's weight decays with the age of the observation behind the intent, exp(-age / tau):
  a stale intent bends the plan less (the exponential decay of a stale VLM choice of Peng et
  al. 2026, arXiv:2606.20458, here over a vocabulary instead of trajectories). A social intent
  (a swerve or a slower speed: the slow policy saw someone to make way for) also widens the
  planner's comfort margin to pedestrians (``intent_margin_m``, decaying the same way): the slow
  policy modulates the planner's parameters, as in LISN (arXiv:2512.09920), where a raw
  heading would only repeat the planner's own choice late.
- **Shield.** The chosen action's rollout gives its time to contact, the first rollout time at
  which the robot would touch a person or a wall; below ``shield_ttc_s`` the command is vetoed
  and the robot slows (same heading), else stops, else takes the action whose contact comes
  latest.

Each output's ``layer`` says who set the command: ``slow`` (the intended action as it is),
``fast`` (the planner's own choice) or ``shield``. The fast layer commands every step, also while
the slow policy's answer is in flight (``commands_while_waiting``): the loop's while-waiting rule
does not apply to it. ``fast`` (make_policy("fast")) is the fast layer and shield alone, tracking
the goal: the hybrid without its slow policy.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from policy.actions import ALL_ACTIONS, HEADINGS, SPEEDS, Action
from policy.base import Decision, Policy, PolicyOutput
from policy.baselines.groundtruth import FrameTruth, frame_truth
from policy.baselines.headings import seek_heading
from policy.baselines.oracle import OraclePolicy, PlannerConfig

_HEADING = np.array([HEADINGS.index(a.heading) for a in ALL_ACTIONS])
_SPEED = np.array([SPEEDS.index(a.speed) for a in ALL_ACTIONS])
TRACKING = ("side", "action")


@dataclass(frozen=True)
class HybridConfig:
    """The fast layer and the shield (SI units)."""

    planner: PlannerConfig = PlannerConfig()
    # How the planner tracks the intent: "side", only the actions on the other side of the
    # goal-seeking heading than the intended one cost (per place), and only speeds above the
    # intended one; "action", every place between an action and the intended one costs.
    track: str = "side"
    # cost per vocabulary place (heading, speed), at age 0
    intent_heading_weight: float = 0.5
    intent_speed_weight: float = 0.5
    intent_tau_s: float = 3.0          # the intent's weight decays as exp(-age / tau)
    # A social intent (a swerve off the goal-seeking heading, or a speed below normal: the slow
    # policy has seen someone to make way for) asks the planner's proximity cost for this much more
    # surface clearance (m) to every pedestrian, at age 0, decaying as the intent's weight does;
    # walls keep the planner's own comfort, so doorways stay passable. 0: off.
    intent_margin_m: float = 0.4
    shield_ttc_s: float = 2.0          # a command whose time to contact is below this is vetoed

    def __post_init__(self) -> None:
        if self.track not in TRACKING:
            raise ValueError(f"HybridConfig.track must be one of {', '.join(TRACKING)}, got {self.track!r}")
        for name in ("intent_heading_weight", "intent_speed_weight", "intent_margin_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"HybridConfig.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        for name in ("intent_tau_s", "shield_ttc_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"HybridConfig.{name} must be a finite number > 0, got {getattr(self, name)!r}")


@dataclass
class Intent(Decision):
    """A slow answer as the fast layer tracks it: the decision, plus its side and the time of the
    observation it was taken on (``offset``: intended heading minus the goal-seeking one, in
    HEADINGS places, + = to the right; None: no intent, an unparseable answer)."""

    offset: int | None = None
    observed_t: float = 0.0


def intent_of(decision: Decision, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Intent:
    """The intent of a slow ``decision`` taken on ``observation``."""
    offset = None
    if not decision.invalid:
        seek = seek_heading(np.asarray(observation["goal"], dtype=float), info.get("camera"))
        offset = HEADINGS.index(decision.action.heading) - HEADINGS.index(seek)
    fields = {k: getattr(decision, k) for k in Decision.__dataclass_fields__}
    return Intent(**fields, offset=offset, observed_t=float(info.get("t", 0.0)))


class IntentPlanner(OraclePolicy):
    """The oracle's planner with a cost for straying from an intent (``track``), and the rollout
    times to contact the shield reads (:meth:`contact_times`)."""

    name = "intent-planner"

    def __init__(self, config: HybridConfig, **kwargs: Any) -> None:
        super().__init__(planner=config.planner, **kwargs)
        self.config = config
        self._track: tuple[int, int, int, float] | None = None   # (seek, intended heading, speed index, weight)
        self._margin_m = 0.0   # the social intent's extra clearance to pedestrians (HybridConfig.intent_margin_m)

    def plan(self, observation: Mapping[str, Any], info: Mapping[str, Any], intent: Intent | None) -> tuple[
            Decision, Action | None]:
        """The planner's decision for this state tracking ``intent``, and the intended action (None without one)."""
        self._track, self._margin_m, intended = None, 0.0, None
        if intent is not None and intent.offset is not None:
            seek = seek_heading(np.asarray(observation["goal"], dtype=float), info.get("camera"))
            heading = min(max(HEADINGS.index(seek) + intent.offset, 0), len(HEADINGS) - 1)
            intended = Action(HEADINGS[heading], intent.action.speed)
            age = max(float(info.get("t", 0.0)) - intent.observed_t, 0.0)
            weight = math.exp(-age / self.config.intent_tau_s)
            self._track = (HEADINGS.index(seek), heading, SPEEDS.index(intended.speed), weight)
            if intent.offset != 0 or intended.speed != "normal":
                self._margin_m = self.config.intent_margin_m * weight
        return self.decide(observation, info), intended

    def _comfort_margins(self, truth: FrameTruth) -> np.ndarray | None:
        if self._margin_m == 0.0:
            return None
        margins = np.zeros(len(truth.ped_positions) + len(truth.walls))
        margins[:len(truth.ped_positions)] = self._margin_m
        return margins

    def _costs(self, truth: FrameTruth, goal_tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        costs, risk = super()._costs(truth, goal_tolerance)
        if self._track is not None:
            seek, heading, speed, weight = self._track
            c = self.config
            if c.track == "action":
                off_heading, off_speed = np.abs(_HEADING - heading), np.abs(_SPEED - speed)
            else:   # the side: the places an action lies beyond the goal-seeking heading, away from the intent
                side = np.sign(heading - seek)
                off_heading, off_speed = np.maximum(0, side * (seek - _HEADING)), np.maximum(0, _SPEED - speed)
            costs = costs + weight * (c.intent_heading_weight * off_heading + c.intent_speed_weight * off_speed)
        return costs, risk

    def contact_times(self, truth: FrameTruth, goal_tolerance: float) -> np.ndarray:
        """(A,) seconds to the first rollout step of each action (ALL_ACTIONS order) where the
        robot touches a person or a wall; inf where its rollout touches none."""
        path, _ = self._rollouts(truth, goal_tolerance)
        times = self.planner.step_s * np.arange(1, path.shape[1] + 1)
        clearance = self._clearances(truth, path, times)
        if clearance.shape[-1] == 0:
            return np.full(len(ALL_ACTIONS), np.inf)
        touching = clearance.min(-1) < 0.0                      # (A, T)
        first = np.where(touching.any(-1), touching.argmax(-1), -1)
        return np.where(first >= 0, times[np.maximum(first, 0)], np.inf)


class HybridPolicy(Policy):
    """``hybrid:<slow>`` (the module docstring); ``slow`` None: the fast layer alone (``fast``)."""

    commands_while_waiting = True

    def __init__(self, slow: Policy | None, config: HybridConfig | None = None, **kwargs: Any) -> None:
        super().__init__(decision_period=slow.decision_period if slow is not None else 1, **kwargs)
        self.slow, self.config = slow, config or HybridConfig()
        self.fast = IntentPlanner(self.config, limits=None if self._limits_from_info else self.limits)
        self.name = "fast" if slow is None else f"hybrid:{slow.name}"
        self.reads_camera = slow is not None and slow.reads_camera

    def __copy__(self) -> HybridPolicy:
        """A lane (policy.base.lanes): its own planner and slow policy state, the slow policy's
        model shared."""
        lane = object.__new__(type(self))
        lane.__dict__.update(self.__dict__)
        lane.fast = copy.copy(self.fast)
        lane.slow = copy.copy(self.slow)
        return lane

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.fast.reset(seed)
        if self.slow is not None:
            self.slow.reset(seed)

    def read_limits(self, info: Mapping[str, Any]) -> None:
        super().read_limits(info)
        for policy in (self.fast, self.slow):
            if policy is not None:
                policy.read_limits(info)

    def _decision_due(self) -> bool:
        return self.slow is not None and super()._decision_due()

    def batches(self) -> bool:
        return self.slow is not None and self.slow.batches()

    def decide(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Intent:
        assert self.slow is not None, "the fast layer alone takes no slow decisions"
        return intent_of(self.slow.decide(observation, info), observation, info)

    def decide_many(self, observations: Sequence[Mapping[str, Any]],
                    infos: Sequence[Mapping[str, Any]]) -> list[Decision]:
        assert self.slow is not None, "the fast layer alone takes no slow decisions"
        return [intent_of(d, o, i) for d, o, i in zip(self.slow.decide_many(observations, infos), observations, infos,
                                                       strict=True)]

    def output(self, observation: Mapping[str, Any], info: Mapping[str, Any], decision: Decision | None,
               elapsed: float) -> PolicyOutput:
        """Every step: the fast layer tracks the intent in force (``decision`` applied now, or the
        held one), then the shield checks its command."""
        decided = decision is not None
        if decided:
            self._held = decision
        self._steps += 1
        intent = self._held if isinstance(self._held, Intent) else None
        plan, intended = self.fast.plan(observation, info, intent)
        action, layer = plan.action, "slow" if intended is not None and plan.action == intended else "fast"
        safe = self.shielded(observation, info, action)
        if safe != action:
            action, layer = safe, "shield"
        command = self.controller.command(action, current=observation.get("velocity"), dt=info.get("dt"))
        said = intent if intent is not None else None
        return PolicyOutput(
            command=command, action=action, text=said.text if said else action.phrase(),
            parts=dict(said.parts) if said else {"final_action": action.phrase()},
            invalid=bool(said.invalid) if said else False, decided=decided, decision_time_s=elapsed,
            prompt=said.prompt if said else None, image=said.image if said else None,
            reason=None if plan.reason is None else dict(plan.reason),
            error=said.error if (said and decided) else None, latency_s=said.latency_s if (said and decided) else None,
            layer=layer)

    def shielded(self, observation: Mapping[str, Any], info: Mapping[str, Any], action: Action) -> Action:
        """``action``, or what the shield puts in its place when its time to contact is below the
        threshold: the same heading slow, then stopped, then the action whose contact comes latest."""
        truth = frame_truth(observation, info)
        ttc = self.fast.contact_times(truth, float(info.get("robot", {}).get("goal_tolerance", 0.5)))
        threshold = self.config.shield_ttc_s
        for candidate in (action, Action(action.heading, "slow"), Action(action.heading, "stop"),
                          Action("straight", "stop")):
            if ttc[ALL_ACTIONS.index(candidate)] >= threshold:
                return candidate
        return ALL_ACTIONS[int(np.argmax(ttc))]


__all__ = ["HybridConfig", "HybridPolicy", "Intent", "IntentPlanner", "intent_of"]
