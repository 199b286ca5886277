"""The robot: a unicycle (v, omega) with speed and acceleration limits."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autospatial_common.geometry import rate_limit

from .scene import RobotSpec


@dataclass
class Robot:
    spec: RobotSpec
    x: float
    y: float
    yaw: float
    v: float = 0.0
    omega: float = 0.0

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def velocity(self) -> np.ndarray:
        return self.v * np.array([math.cos(self.yaw), math.sin(self.yaw)])

    def step(self, v: float, omega: float, dt: float) -> None:
        """Track the commanded (v, omega) within the speed and acceleration limits, then integrate."""
        limits = self.spec.limits
        v_cmd, w_cmd = limits.clip(v, omega)
        self.v = rate_limit(self.v, v_cmd, limits.a_max, dt)
        self.omega = rate_limit(self.omega, w_cmd, limits.alpha_max, dt)
        # exact unicycle integration over the step (arc of constant curvature)
        if abs(self.omega) > 1e-9:
            yaw_new = self.yaw + self.omega * dt
            r = self.v / self.omega
            self.x += r * (math.sin(yaw_new) - math.sin(self.yaw))
            self.y -= r * (math.cos(yaw_new) - math.cos(self.yaw))
        else:
            yaw_new = self.yaw
            self.x += self.v * dt * math.cos(self.yaw)
            self.y += self.v * dt * math.sin(self.yaw)
        self.yaw = (yaw_new + math.pi) % (2 * math.pi) - math.pi
