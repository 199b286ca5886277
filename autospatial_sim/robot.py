"""The robot: a unicycle (v, omega) with speed and acceleration limits."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .geometry import wrap_angle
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

    def step(self, command: np.ndarray, dt: float) -> None:
        """Track the commanded (v, omega) within the speed and acceleration limits, then integrate."""
        s = self.spec
        v_cmd = float(np.clip(command[0], 0.0, s.max_speed))
        w_cmd = float(np.clip(command[1], -s.max_angular_speed, s.max_angular_speed))
        self.v += float(np.clip(v_cmd - self.v, -s.max_accel * dt, s.max_accel * dt))
        self.omega += float(np.clip(w_cmd - self.omega, -s.max_angular_accel * dt, s.max_angular_accel * dt))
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
        self.yaw = float(wrap_angle(yaw_new))
