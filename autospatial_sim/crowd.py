"""Pedestrians moved by pysocialforce, with the library's quirks handled in one place.

Quirks of pysocialforce 1.1.2 handled here:
- importing it sets the root logger to DEBUG and opens `file.log` in the working directory:
  `import_pysocialforce` blocks the file and restores the logging state;
- the step width comes from a config key the scene table never reaches: set on `peds` directly;
- max speed = 1.3 x the *initial* speed, so agents created at rest never move: the preferred
  speeds are written into `initial_speeds` (scaled by 1/1.3 so pedestrians walk at the preferred
  speed, which the desired force uses as its target).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .scene import SceneInstance, sample_point

_psf = None


def import_pysocialforce():
    """Import pysocialforce without its logging side effects."""
    global _psf
    if _psf is None:
        root = logging.getLogger()
        level, handlers = root.level, list(root.handlers)
        real_file_handler, disabled = logging.FileHandler, logging.root.manager.disable
        logging.FileHandler = lambda *a, **k: logging.NullHandler()  # no file.log in the user's cwd
        logging.disable(logging.CRITICAL)  # and no DEBUG flood while it imports matplotlib
        try:
            import pysocialforce
        finally:
            logging.FileHandler = real_file_handler
            logging.disable(disabled)
            for handler in list(root.handlers):
                if handler not in handlers:
                    root.removeHandler(handler)
            root.setLevel(level)
        _psf = pysocialforce
    return _psf


ARRIVAL_DISTANCE = 0.5  # pysocialforce stops an agent within 0.5 m of its goal
ROBOT_REPULSION = 4.0        # m/s^2 at contact
ROBOT_REPULSION_RANGE = 0.6  # m, decay length of the surface distance


class RobotRepulsion:
    """Extra push away from the robot's surface: pysocialforce sees the robot as just another
    0.35 m agent, which lets pedestrians brush past it; people give a machine more room."""

    def __init__(self, crowd: "Crowd"):
        self.crowd = crowd

    def get_force(self) -> np.ndarray:
        state = self.crowd.sim.peds.state
        away = state[:-1, 0:2] - state[-1, 0:2]
        dist = np.sqrt((away * away).sum(axis=1)) + 1e-9
        gap = np.maximum(dist - self.crowd.radius - self.crowd.robot_radius, 0.0)
        facing = -(state[:-1, 2:4] * away).sum(axis=1)  # > 0 when walking towards the robot
        weight = np.where(facing > -0.17 * dist * np.sqrt((state[:-1, 2:4] ** 2).sum(axis=1)), 1.0, 0.5)
        force = np.zeros((len(state), 2))
        force[:-1] = away * (weight * ROBOT_REPULSION * np.exp(-gap / ROBOT_REPULSION_RANGE) / dist)[:, None]
        return force


@dataclass
class Arrival:
    index: int
    old_id: int
    new_id: int | None  # set when the pedestrian was replaced by a new one


class Crowd:
    """N pedestrians (+ the robot as an extra agent when they react to it)."""

    def __init__(self, instance: SceneInstance, dt: float, rng: np.random.Generator):
        psf = import_pysocialforce()
        spec = instance.spec
        self.spec, self.rng, self.dt = spec, rng, dt
        self.react_to_robot = spec.react_to_robot
        starts = instance.pedestrians
        n = len(starts)
        self.ids = np.arange(n)
        self._next_id = n
        self.groups = [s.group for s in starts]
        self.flow = np.array([s.flow for s in starts], int)
        self.standing = np.array([s.standing for s in starts], bool)
        self.outbound = np.ones(n, bool)  # walking from the start region towards the goal region
        self.wait_until = np.full(n, -1.0)  # end of the current dwell at a goal (s), -1 when walking
        self.t = 0.0
        self.radius = spec.pedestrian_radius
        self.robot_radius = spec.robot.radius
        self.walked = np.zeros(n)  # distance walked, drives the gait phase

        pos = np.array([s.position for s in starts], float).reshape(-1, 2)
        goal = np.array([s.goal for s in starts], float).reshape(-1, 2)
        speed = np.array([0.0 if s.standing else s.speed for s in starts])
        self.preferred = speed
        direction = goal - pos
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        vel = np.where(norm > 1e-9, direction / np.maximum(norm, 1e-9), 0.0) * speed[:, None]
        state = np.hstack([pos, vel, goal])
        if self.react_to_robot:  # the robot is the last agent; its row is overwritten every step
            state = np.vstack([state, [*instance.robot_start, 0, 0, *instance.robot_start]])
        members: dict[int, list[int]] = {}
        for i, g in enumerate(self.groups):
            if g is not None:
                members.setdefault(g, []).append(i)
        segs = spec.obstacle_segments
        obstacles = [(x0, x1, y0, y1) for x0, y0, x1, y1 in segs] if len(segs) else None
        self.sim = psf.Simulator(state, groups=list(members.values()), obstacles=obstacles)
        peds = self.sim.peds
        peds.step_width = dt
        preferred = np.append(speed, 1.0) if self.react_to_robot else speed
        peds.initial_speeds = preferred / peds.max_speed_multiplier
        peds.max_speeds = preferred.copy()
        peds.ped_states.clear()  # the library keeps every past state; we keep our own history
        peds.group_states.clear()
        if self.react_to_robot:
            self.sim.forces.append(RobotRepulsion(self))
        self._bind_views()

    @property
    def n(self) -> int:
        return len(self.ids)

    def _bind_views(self) -> None:
        """Views into the library's state array (it updates that array in place every step)."""
        self._state = self.sim.peds.state
        rows = self._state[: len(self.ids)]
        self.positions, self.velocities, self.goals = rows[:, 0:2], rows[:, 2:4], rows[:, 4:6]

    def step(self, robot_xy: np.ndarray, robot_velocity: np.ndarray) -> list[Arrival]:
        if self.sim.peds.state is not self._state:
            self._bind_views()
        state = self._state
        if self.react_to_robot:
            state[-1, 0:2] = robot_xy
            state[-1, 2:4] = robot_velocity
            state[-1, 4:6] = robot_xy + robot_velocity * 10.0
        before = self.positions.copy()
        self.sim.step_once()
        if self.sim.peds.state is not self._state:
            self._bind_views()
            state = self._state
        if self.react_to_robot:  # the robot moves by its own dynamics, not by forces
            state[-1, 0:2] = robot_xy
            state[-1, 2:4] = robot_velocity
        self.t += self.dt
        moved = self.positions - before
        self.walked += np.sqrt((moved * moved).sum(axis=1))
        # the library keeps a copy of every state; drop it so long episodes stay flat in memory
        self.sim.peds.ped_states.clear()
        self.sim.peds.group_states.clear()
        return self._handle_arrivals()

    def _members(self, i: int) -> np.ndarray:
        g = self.groups[i]
        return np.array([i]) if g is None else np.array([j for j, h in enumerate(self.groups) if h == g])

    def _handle_arrivals(self) -> list[Arrival]:
        """New goals (walk back and forth) or new people, as the scene's `on_goal` says."""
        if self.spec.on_goal == "stop":
            return []
        to_goal = self.goals - self.positions
        reached = (to_goal * to_goal).sum(axis=1) < ARRIVAL_DISTANCE**2
        if not reached.any():
            return []
        arrivals, handled = [], set()
        for i in np.flatnonzero(reached):
            members = self._members(int(i))
            if i in handled or self.standing[i] or not reached[members].all():
                continue  # a group turns around only when all of it has arrived
            handled.update(members.tolist())
            flow = self.spec.flows[self.flow[i]]
            offsets = self.goals[members] - self.goals[members].mean(axis=0)
            if self.spec.on_goal == "new_goal":
                if self.wait_until[i] >= 0:  # already standing there for its dwell time
                    if self.t < self.wait_until[i]:
                        continue
                    self.wait_until[members] = -1.0
                elif flow.dwell[1] > 0:  # stand a while (stopping, then started moving)
                    self.wait_until[members] = self.t + self.rng.uniform(*flow.dwell)
                    continue
                self.outbound[members] = ~self.outbound[members]
                region = flow.goal if self.outbound[i] else flow.start
                self.goals[members] = sample_point(self.rng, region, [], self.spec, 0.0) + offsets
                arrivals += [Arrival(int(j), int(self.ids[j]), None) for j in members]
                continue
            others = [p for j, p in enumerate(self.positions) if j not in members]
            anchor = sample_point(self.rng, flow.start, others, self.spec, 2 * self.radius + 0.2)
            goal = np.array([self.rng.uniform(*flow.goal[0]), self.rng.uniform(*flow.goal[1])])
            for j, offset in zip(members, offsets):
                self.positions[j] = anchor + offset
                self.goals[j] = goal + offset
                direction = goal - anchor
                self.velocities[j] = direction / max(np.linalg.norm(direction), 1e-9) * self.preferred[j]
                old = int(self.ids[j])
                self.ids[j] = self._next_id
                self._next_id += 1
                self.walked[j] = 0.0
                self.outbound[j] = True
                arrivals.append(Arrival(int(j), old, int(self.ids[j])))
        return arrivals
