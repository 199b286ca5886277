"""Turn a vocabulary action into a (v, omega) command within the robot's limits.

The limits come from the caller (the env's action space bounds and the robot's accelerations),
never from the simulator package: ``RobotLimits.from_action_space(env.action_space, ...)``.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from policy.actions import Action

# Fraction of v_max per speed choice and of omega_max per heading choice (+ = counter-clockwise = left).
SPEED_FRACTIONS: dict[str, float] = {"stop": 0.0, "slow": 0.4, "normal": 1.0}
TURN_FRACTIONS: dict[str, float] = {
    "left": 0.8,
    "slightly_left": 0.3,
    "straight": 0.0,
    "slightly_right": -0.3,
    "right": -0.8,
}


@dataclass(frozen=True)
class RobotLimits:
    """Velocity and acceleration limits of a unicycle robot (SI units; None = unlimited).

    Defaults are those of a scene's ``[robot]`` table when it sets none.
    """

    v_max: float = 1.2
    omega_max: float = 1.5
    v_max_back: float = 0.0
    a_max: float | None = 1.5
    alpha_max: float | None = 4.0

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RobotLimits.{name} must be > 0, got {getattr(self, name)}")
        if self.v_max_back < 0:
            raise ValueError(f"RobotLimits.v_max_back must be >= 0, got {self.v_max_back}")
        for name in ("a_max", "alpha_max"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"RobotLimits.{name} must be > 0 or None, got {value}")

    @classmethod
    def from_action_space(cls, space: Any, a_max: float | None = None, alpha_max: float | None = None) -> "RobotLimits":
        """Limits from a ``Box([-v_back, -omega_max], [v_max, omega_max])`` action space."""
        low, high = np.asarray(space.low, dtype=float), np.asarray(space.high, dtype=float)
        if low.shape != (2,) or high.shape != (2,):
            raise ValueError(f"action space must be a 2-D Box (v, omega), got low={low}, high={high}")
        return cls(v_max=float(high[0]), omega_max=float(high[1]), v_max_back=float(max(-low[0], 0.0)),
                   a_max=a_max, alpha_max=alpha_max)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "RobotLimits":
        """Limits from a dict with (a subset of) the field names; unknown keys are an error."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown robot limit(s) {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**{k: (None if v is None else float(v)) for k, v in values.items()})

    @classmethod
    def from_robot_info(cls, robot: Mapping[str, Any], default: "RobotLimits | None" = None) -> "RobotLimits":
        """Limits from ``info["robot"]`` where it carries them (``max_speed``, ``max_angular_speed``,
        ``max_accel``, ``max_angular_accel``), the rest from ``default``."""
        base = default or cls()
        keys = {"v_max": "max_speed", "omega_max": "max_angular_speed", "a_max": "max_accel",
                "alpha_max": "max_angular_accel"}
        found = {field_name: float(robot[key]) for field_name, key in keys.items() if robot.get(key) is not None}
        return dataclasses.replace(base, **found) if found else base

    def clip(self, v: float, omega: float) -> tuple[float, float]:
        """(v, omega) clipped to the velocity bounds."""
        return (float(np.clip(v, -self.v_max_back, self.v_max)),
                float(np.clip(omega, -self.omega_max, self.omega_max)))


@dataclass
class ActionController:
    """Maps an :class:`Action` to a (v, omega) command, rate-limited by the accelerations."""

    limits: RobotLimits = field(default_factory=RobotLimits)
    speed_fractions: Mapping[str, float] = field(default_factory=lambda: dict(SPEED_FRACTIONS))
    turn_fractions: Mapping[str, float] = field(default_factory=lambda: dict(TURN_FRACTIONS))

    def target(self, action: Action) -> tuple[float, float]:
        """The steady-state (v, omega) of an action (stop + a side = turn in place)."""
        v = self.speed_fractions[action.speed] * self.limits.v_max
        omega = self.turn_fractions[action.heading] * self.limits.omega_max
        return self.limits.clip(v, omega)

    def command(self, action: Action, current: tuple[float, float] | None = None,
                dt: float | None = None) -> np.ndarray:
        """(v, omega) float32 for ``env.step``: the target, moved from ``current`` by at most a*dt."""
        v, omega = self.target(action)
        if current is not None and dt is not None and dt > 0:
            v = _step_towards(float(current[0]), v, self.limits.a_max, dt)
            omega = _step_towards(float(current[1]), omega, self.limits.alpha_max, dt)
        v, omega = self.limits.clip(v, omega)
        return np.array([v, omega], dtype=np.float32)


def _step_towards(current: float, target: float, rate: float | None, dt: float) -> float:
    if rate is None:
        return target
    return current + float(np.clip(target - current, -rate * dt, rate * dt))
