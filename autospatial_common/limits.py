"""The robot's velocity and acceleration limits: one type for the env, the controller and the planners."""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

# The keys of the limits in the env's ``info["robot"]`` (docs/ARCHITECTURE.md) and in a scene's
# ``[robot]`` table: the user-facing names of the fields.
INFO_KEYS = {"v_max": "max_speed", "omega_max": "max_angular_speed", "a_max": "max_accel",
             "alpha_max": "max_angular_accel"}


@dataclass(frozen=True)
class RobotLimits:
    """Velocity and acceleration limits of a unicycle robot (SI units; accelerations None = unlimited).

    Defaults are those of a scene's ``[robot]`` table when it sets none.
    """

    v_max: float = 1.2          # m/s forward
    omega_max: float = 1.5      # rad/s either way
    v_max_back: float = 0.0     # m/s backwards (0: the robot never reverses)
    a_max: float | None = 1.5   # m/s^2
    alpha_max: float | None = 4.0  # rad/s^2

    def __post_init__(self) -> None:
        for name in ("v_max", "omega_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"RobotLimits.{name} must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.v_max_back) and self.v_max_back >= 0):
            raise ValueError(f"RobotLimits.v_max_back must be a finite number >= 0, got {self.v_max_back!r}")
        for name in ("a_max", "alpha_max"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"RobotLimits.{name} must be a finite number > 0 or None, got {value!r}")

    @classmethod
    def from_action_space(cls, space: Any, a_max: float | None = None, alpha_max: float | None = None) -> RobotLimits:
        """Limits from a ``Box([-v_back, -omega_max], [v_max, omega_max])`` action space (any object
        with ``low`` and ``high``), accelerations as given."""
        import numpy as np

        low, high = np.asarray(space.low, dtype=float), np.asarray(space.high, dtype=float)
        if low.shape != (2,) or high.shape != (2,):
            raise ValueError(f"action space must be a 2-D Box (v, omega), got low={low}, high={high}")
        return cls(v_max=float(high[0]), omega_max=float(high[1]), v_max_back=float(max(-low[0], 0.0)),
                   a_max=a_max, alpha_max=alpha_max)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> RobotLimits:
        """Limits from a dict with (a subset of) the field names; unknown keys are an error."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown robot limit(s) {sorted(unknown)}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**{k: (None if v is None else float(v)) for k, v in values.items()})

    @classmethod
    def from_robot_info(cls, robot: Mapping[str, Any], default: RobotLimits | None = None) -> RobotLimits:
        """Limits from ``info["robot"]`` where it carries them (``max_speed``, ``max_angular_speed``,
        ``max_accel``, ``max_angular_accel``), the rest from ``default``."""
        base = default or cls()
        found = {name: float(robot[key]) for name, key in INFO_KEYS.items() if robot.get(key) is not None}
        return dataclasses.replace(base, **found) if found else base

    def to_info(self) -> dict[str, float | None]:
        """The limits under their ``info["robot"]`` keys."""
        return {key: getattr(self, name) for name, key in INFO_KEYS.items()}

    def clip(self, v: float, omega: float) -> tuple[float, float]:
        """(v, omega) clipped to the velocity bounds (Python floats: called every env step)."""
        v, omega = float(v), float(omega)
        low = -self.v_max_back if self.v_max_back else 0.0   # never -0.0 into the trajectories
        v = low if v < low else self.v_max if v > self.v_max else v
        omega = -self.omega_max if omega < -self.omega_max else self.omega_max if omega > self.omega_max else omega
        return v, omega
