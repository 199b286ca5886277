"""Turn a vocabulary action into a (v, omega) command within the robot's limits.

The limits are the env's own type (``autospatial_common.limits.RobotLimits``), read from
``info["robot"]`` by the policy base class; the policy package never imports the simulator.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from autospatial_common.geometry import rate_limit
from autospatial_common.limits import RobotLimits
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
            v = rate_limit(float(current[0]), v, self.limits.a_max, float(dt))
            omega = rate_limit(float(current[1]), omega, self.limits.alpha_max, float(dt))
        v, omega = self.limits.clip(v, omega)
        return np.array([v, omega], dtype=np.float32)


__all__ = ["ActionController", "RobotLimits", "SPEED_FRACTIONS", "TURN_FRACTIONS"]
