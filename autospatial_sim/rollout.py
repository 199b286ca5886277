"""The one episode loop: any env with the Gymnasium API, any policy, hooks for what each caller keeps.

``generate`` (dataset frames), ``evaluate`` (trajectory rows), ``record_episode`` (Rerun),
``preview`` (camera frames) and ``dagger`` (visited states) all run their episodes through
:func:`rollout`, so an episode unfolds the same whoever runs it, and it ends in one vocabulary,
:class:`Outcome`.

A policy is anything with ``reset(seed=...)`` and ``act(observation, info)`` returning an object
with a ``command`` attribute (the ``(v, omega)`` for ``env.step``): the simulator never imports
the policy package.

The loop, for hooks ``h``::

    observation, info = env.reset(seed)        -> h.on_reset(observation, info)
    repeat:
        output = policy.act(observation, info) -> h.on_act(observation, info, output)
        (stop here if max_steps env steps were taken: the decision is seen, never executed)
        observation, ..., info = env.step(output.command)
                                               -> h.on_step(observation, info, output)
    until terminated or truncated              -> h.on_end(result)
"""
from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol


class Outcome(str, enum.Enum):
    """How an episode ended. Its value is the word written in every output file."""

    GOAL = "goal"            # the robot reached the goal
    COLLISION = "collision"  # it touched a pedestrian or a wall (a collision on the goal step counts)
    TIMEOUT = "timeout"      # the time limit (or the caller's max_steps) ran out first

    def __str__(self) -> str:
        return self.value

    @classmethod
    def of_events(cls, events: Mapping[str, Any]) -> Outcome:
        """The outcome of the env's final ``info["events"]``."""
        if events.get("collision"):
            return cls.COLLISION
        if events.get("goal_reached"):
            return cls.GOAL
        return cls.TIMEOUT


class PolicyLike(Protocol):
    def reset(self, seed: int | None = None) -> None: ...
    def act(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Any: ...


class RolloutHook:
    """Override what you need; every method is called in the order of the module docstring."""

    def on_reset(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        """After ``env.reset``."""

    def on_act(self, observation: Mapping[str, Any], info: Mapping[str, Any], output: Any) -> None:
        """The state the policy saw and what it decided there."""

    def on_step(self, observation: Mapping[str, Any], info: Mapping[str, Any], output: Any) -> None:
        """The state after ``env.step(output.command)``."""

    def on_end(self, result: RolloutResult) -> None:
        """Once, when the episode is over (also after a ``max_steps`` cut)."""


@dataclass(frozen=True)
class RolloutResult:
    outcome: Outcome
    steps: int                      # env steps taken
    info: Mapping[str, Any]         # the final info
    episode_id: str
    decision_time_s: float          # summed over the policy's decisions


def rollout(env: Any, policy: PolicyLike, seed: int | None, hooks: Sequence[RolloutHook] = (), *,
            max_steps: int | None = None) -> RolloutResult:
    """Run one episode of ``policy`` in ``env`` from ``env.reset(seed=seed)`` to its end.

    ``max_steps``: end the episode (as a timeout) after this many env steps. Without it the env
    must end the episode itself; one that runs more than two steps past its ``info["time_limit"]``
    is an error rather than an endless loop."""
    observation, info = env.reset(seed=seed)
    policy.reset(seed=seed)
    for hook in hooks:
        hook.on_reset(observation, info)
    guard = None
    if max_steps is None and info.get("time_limit") and info.get("dt"):
        guard = int(float(info["time_limit"]) / float(info["dt"])) + 2
    steps, decision_s, ended = 0, 0.0, False
    while True:
        output = policy.act(observation, info)
        decision_s += float(getattr(output, "decision_time_s", 0.0) or 0.0)
        for hook in hooks:
            hook.on_act(observation, info, output)
        if max_steps is not None and steps >= max_steps:
            break
        observation, _, terminated, truncated, info = env.step(output.command)
        steps += 1
        for hook in hooks:
            hook.on_step(observation, info, output)
        if terminated or truncated:
            ended = True
            break
        if guard is not None and steps > guard:
            raise RuntimeError(f"episode {info.get('episode_id')}: the env did not end at its time limit")
    outcome = Outcome.of_events(info.get("events", {})) if ended else Outcome.TIMEOUT
    result = RolloutResult(outcome, steps, info, str(info.get("episode_id") or f"episode-s{seed}"), decision_s)
    for hook in hooks:
        hook.on_end(result)
    return result
