"""The oracle planner: a sampling planner over the 15 actions on the ground truth in ``info``,
or on the robot's perception when asked (``oracle:perceived``: the tracks of a noisy ``--perception``).

Its choice, and the reason it gives, are also the automatic round 2 of the generated dataset
(the expert of DAgger and DART).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from autospatial_common.geometry import point_segment_distance, rate_limit, wrap_angle
from policy.actions import ALL_ACTIONS, HEADINGS, Action
from policy.base import Decision, Policy, baseline_decision
from policy.baselines.groundtruth import FrameTruth, frame_truth
from policy.baselines.headings import seek_heading


@dataclass(frozen=True)
class PlannerConfig:
    """Weights and horizons of the oracle's sampling planner (SI units)."""

    horizon_s: float = 3.0  # each action is rolled out this long
    commit_s: float = 1.0  # the action is held this long, then the rollout steers to the goal
    step_s: float = 0.2
    comfort_m: float = 0.6  # surface clearance below which the proximity cost grows
    w_collision: float = 100.0
    w_proximity: float = 20.0
    w_progress: float = 1.0
    w_heading: float = 0.3  # end heading away from the goal (per rad)
    w_switch: float = 0.05  # hysteresis against chattering between near-equal actions
    # A social convention, for the choice only: each heading step left of the goal-seeking heading
    # costs this much, so of two near-equal swerves the robot passes on the right (right-hand
    # traffic). It also makes the expert's choices consistent enough for a model to learn them.
    w_keep_right: float = 0.1
    # Farther than this from the goal, a goal-seeking action (seek_heading at normal speed) whose
    # rollout comes near no one is taken as it is: with a clear way the robot heads for the goal,
    # as the explanation says, rather than whatever the end-heading term prefers.
    seek_when_clear_m: float = 1.5
    discount: float = 0.9  # per second: near-term risk counts more
    # Only the reason, never the choice: a pedestrian moving sideways at least this fast (m/s),
    # towards the side opposite to the robot's swerve, is passed behind.
    crossing_speed: float = 0.3


def _any_risk(risk: np.ndarray) -> bool:
    """Some obstacle costs something on this rollout (``risk``: one cost per obstacle)."""
    return bool(risk.size and risk.max() > 0)


_HEADING_INDEX = np.array([HEADINGS.index(a.heading) for a in ALL_ACTIONS])  # 0 = left ... 4 = right


class OraclePolicy(Policy):
    """Rolls each of the 15 actions forward against constant-velocity pedestrians and the walls.

    The goal-seeking action is ``seek_heading`` (the goal's zone in the frame's camera, as the
    round-2 question states it) at normal speed. When its rollout comes near no pedestrian or wall
    (and the goal is farther than ``seek_when_clear_m``) it is taken. Otherwise the planner picks
    the action of least cost = collision + proximity (surface distances) - progress to the goal +
    small heading, switching and keep-right terms. Reads the ground truth in ``info``.

    Each decision also says why (``Decision.reason``), from the planner's own costs. The
    constraining obstacle is the pedestrian or wall (``wall``: its index in ``info["walls"]``), or the
    region an avoid_region task keeps the robot out of (``region``: its name; its edges are walls to
    the planner), with the largest share of the collision + proximity cost of the
    goal-seeking rollout; if that rollout has none, the one of the chosen rollout (the robot
    keeps its distance from it); if neither has any, the way is clear. The relation compares the
    chosen action with the goal-seeking one, in this order: a stop is ``yield``; a heading left
    (right) of the goal-seeking one is ``pass_left`` (``pass_right``), the robot going round the
    obstacle on the robot's left (right), so the obstacle stays on its right (left), or
    ``pass_behind`` for a pedestrian moving sideways the other way (the robot heads to where it
    came from); the same heading at slow speed is ``slow_down``; otherwise ``keep_distance``. A
    side that would contradict the chosen heading (a swerve right of "left" that is still
    "slightly_left") is not named: ``keep_distance``.

    Gestures (info's ``gesture``): a pedestrian signalling "stop" (the env shows it only while the
    person is ahead of the robot, within the scene's ``gesture_range`` and facing it) makes the
    robot stop until the hand comes down, reason ``yield`` with ``gesture: "stop"``, before any
    rollout is weighed: the person's request, not a cost to trade. One waving the robot on
    ("proceed") is planned round like anyone standing; the reason names it with
    ``gesture: "proceed"`` when it is the constraining obstacle or the way is otherwise clear (then
    with no relation: the robot goes on as it was waved to).
    """

    name = "oracle"
    reads_camera = False

    def __init__(self, planner: PlannerConfig | None = None, perceived: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.planner = planner or PlannerConfig()
        self.perceived = bool(perceived)   # plan on the robot's perception (``oracle:perceived``)
        self._last: Action | None = None

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._last = None

    def decide(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Decision:
        truth = frame_truth(observation, info, self.perceived)
        signalled = self._stop_signal(truth)
        if signalled is not None:
            self._last = YIELD_TO_SIGNAL
            return baseline_decision(YIELD_TO_SIGNAL, reason={"kind": "pedestrian", "id": truth.ped_ids[signalled],
                                                               "relation": "yield", "gesture": "stop"})
        tolerance = float(info.get("robot", {}).get("goal_tolerance", 0.5))
        costs, obstacle_risk = self._costs(truth, tolerance)
        seek = Action(seek_heading(truth.goal, info.get("camera")), "normal")
        if (np.linalg.norm(truth.goal) > self.planner.seek_when_clear_m
                and not _any_risk(obstacle_risk[ALL_ACTIONS.index(seek)])):
            action = seek
        else:
            if self._last is not None:
                costs = costs + self.planner.w_switch * np.array([a != self._last for a in ALL_ACTIONS], dtype=float)
            costs = costs + self.planner.w_keep_right * np.maximum(0, HEADINGS.index(seek.heading) - _HEADING_INDEX)
            action = ALL_ACTIONS[int(np.argmin(costs))]
        self._last = action
        return baseline_decision(action, reason=self._waved_on(truth, self._reason(truth, obstacle_risk, action, seek)))

    @staticmethod
    def _stop_signal(truth: FrameTruth) -> int | None:
        """The nearest pedestrian signalling "stop", or None."""
        raised = [k for k, g in enumerate(truth.ped_gestures) if g == "stop"]
        return min(raised, key=lambda k: float(np.linalg.norm(truth.ped_positions[k]))) if raised else None

    @staticmethod
    def _waved_on(truth: FrameTruth, reason: dict[str, Any]) -> dict[str, Any]:
        """``reason``, naming the pedestrian that waves the robot on (the nearest ahead) when the way is
        otherwise clear, or marking it when that pedestrian is the constraining one."""
        if "proceed" not in truth.ped_gestures:
            return reason
        wavers = [k for k, g in enumerate(truth.ped_gestures) if g == "proceed"]
        if reason["kind"] == "pedestrian":
            named = next((k for k in wavers if truth.ped_ids[k] == reason["id"]), None)
            return {**reason, "gesture": "proceed"} if named is not None else reason
        if reason["kind"] == "clear":
            k = min(wavers, key=lambda k: float(np.linalg.norm(truth.ped_positions[k])))
            return {"kind": "pedestrian", "id": truth.ped_ids[k], "relation": None, "gesture": "proceed"}
        return reason

    def action_costs(self, truth: FrameTruth, goal_tolerance: float = 0.5) -> np.ndarray:
        """Cost of each action of ``ALL_ACTIONS`` (same order)."""
        return self._costs(truth, goal_tolerance)[0]

    def _costs(self, truth: FrameTruth, goal_tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        """Costs (A,), and each obstacle's collision + proximity cost (A, N + M): the pedestrians
        of ``truth`` in order, then its walls."""
        p = self.planner
        path, yaw_end = self._rollouts(truth, goal_tolerance)  # (A, T, 2), (A,)
        times = p.step_s * np.arange(1, path.shape[1] + 1)
        per_obstacle = self._clearances(truth, path, times)  # (A, T, K)
        margins = self._comfort_margins(truth)
        # what the proximity cost reads: each obstacle's clearance less the extra margin asked of it
        near_obstacle = per_obstacle if margins is None else per_obstacle - margins
        clearance = per_obstacle.min(-1) if per_obstacle.shape[-1] else np.full(path.shape[:2], np.inf)
        near = near_obstacle.min(-1) if per_obstacle.shape[-1] else clearance
        progress = np.linalg.norm(truth.goal) - np.linalg.norm(path[:, -1] - truth.goal, axis=1)
        to_goal = truth.goal[None, :] - path[:, -1]
        bearing = np.arctan2(to_goal[:, 1], to_goal[:, 0]) - yaw_end
        reached = np.linalg.norm(to_goal, axis=1) <= goal_tolerance
        heading = np.where(reached, 0.0, np.abs(wrap_angle(bearing)))
        costs = self._risk(clearance, times, near) - p.w_progress * progress + p.w_heading * heading
        return costs, self._risk(np.moveaxis(per_obstacle, -1, 1), times, np.moveaxis(near_obstacle, -1, 1))

    def _comfort_margins(self, truth: FrameTruth) -> np.ndarray | None:
        """Surface clearance (m) asked of each obstacle (the pedestrians of ``truth``, then its
        walls) beyond ``comfort_m`` by the proximity cost; None: none (the oracle's own)."""
        return None

    def _risk(self, clearance: np.ndarray, times: np.ndarray, near: np.ndarray) -> np.ndarray:
        """Collision + proximity cost of surface clearances (..., T) along rollouts; ``near``: the
        clearances the proximity cost reads (``clearance`` less the comfort margins)."""
        p = self.planner
        steps = clearance.shape[-1]
        weights = p.discount ** times
        collided = clearance < 0
        first = np.where(collided.any(-1), collided.argmax(-1), steps)
        collision = p.w_collision * collided.any(-1) * (1.0 + (steps - first) / steps)
        proximity = p.w_proximity * (weights * np.maximum(0.0, p.comfort_m - near) ** 2).sum(-1) * p.step_s
        return collision + proximity

    def _reason(self, truth: FrameTruth, obstacle_risk: np.ndarray, chosen: Action, seek: Action) -> dict[str, Any]:
        """Why ``chosen`` was picked (the rule of the class docstring); ``seek``: the goal-seeking action."""
        n_peds = len(truth.ped_positions)
        for rollout in (seek, chosen):
            risk = obstacle_risk[ALL_ACTIONS.index(rollout)]
            if not _any_risk(risk):
                continue
            k = int(np.argmax(risk))
            lateral = float(truth.ped_velocities[k, 1]) if k < n_peds else None
            relation = (reason_relation(chosen, seek, lateral, self.planner.crossing_speed) if rollout is seek
                        else "keep_distance")
            if k < n_peds:
                return {"kind": "pedestrian", "id": truth.ped_ids[k] if truth.ped_ids else None, "relation": relation}
            # an edge of the region the task keeps the robot out of
            if truth.info_walls is not None and k - n_peds >= truth.info_walls:
                return {"kind": "region", "id": None, "relation": relation, "region": truth.region}
            # which of info["walls"]: the labeler names the wall (its place, a corner, a doorway)
            return {"kind": "wall", "id": None, "relation": relation, "wall": k - n_peds}
        return {"kind": "clear", "id": None, "relation": None}

    def _rollouts(self, truth: FrameTruth, goal_tolerance: float) -> tuple[np.ndarray, np.ndarray]:
        p, lim = self.planner, self.limits
        targets = np.array([self.controller.target(a) for a in ALL_ACTIONS])  # (A, 2)
        n = len(ALL_ACTIONS)
        x, y, yaw = np.zeros(n), np.zeros(n), np.zeros(n)
        v = np.full(n, truth.velocity[0])
        w = np.full(n, truth.velocity[1])
        done = np.zeros(n, dtype=bool)
        steps = max(1, int(round(p.horizon_s / p.step_s)))
        commit = int(round(p.commit_s / p.step_s))
        path = np.zeros((n, steps, 2))
        for k in range(steps):
            v_cmd, w_cmd = targets[:, 0], targets[:, 1]
            if k >= commit:  # after the committed part, steer towards the goal at the action's speed
                bearing = wrap_angle(np.arctan2(truth.goal[1] - y, truth.goal[0] - x) - yaw)
                w_cmd = np.clip(2.0 * bearing, -lim.omega_max, lim.omega_max)
            v = rate_limit(v, v_cmd, lim.a_max, p.step_s)
            w = rate_limit(w, w_cmd, lim.alpha_max, p.step_s)
            v = np.where(done, 0.0, v)
            yaw = yaw + w * p.step_s
            x = x + v * np.cos(yaw) * p.step_s
            y = y + v * np.sin(yaw) * p.step_s
            done |= np.hypot(truth.goal[0] - x, truth.goal[1] - y) <= goal_tolerance
            path[:, k, 0], path[:, k, 1] = x, y
        return path, yaw

    def _clearances(self, truth: FrameTruth, path: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Surface clearance (A, T, N + M) of every rollout step to each pedestrian, then each wall."""
        n, steps = path.shape[:2]
        parts = [np.empty((n, steps, 0))]
        if len(truth.ped_positions):
            # (T, N, 2): constant velocities
            peds = truth.ped_positions[None, :, :] + times[:, None, None] * truth.ped_velocities[None, :, :]
            parts.append(np.linalg.norm(path[:, :, None, :] - peds[None], axis=-1) - truth.robot_radius
                         - truth.ped_radii)
        if len(truth.walls):
            flat = path.reshape(-1, 2)
            parts.append(point_segment_distance(flat, truth.walls).reshape(n, steps, -1) - truth.robot_radius)
        return np.concatenate(parts, axis=-1)


YIELD_TO_SIGNAL = Action("straight", "stop")   # standing still for a raised hand


def reason_relation(chosen: Action, seek: Action, lateral_speed: float | None, crossing_speed: float) -> str:
    """How ``chosen`` deals with the obstacle that makes ``seek`` (the goal-seeking action) costly
    (``OraclePolicy``'s rule); ``lateral_speed``: the pedestrian's robot-frame y speed (+ = moving
    left), None for a wall."""
    if chosen.speed == "stop":
        return "yield"
    turn = HEADINGS.index(seek.heading) - HEADINGS.index(chosen.heading)  # > 0: chosen is left of seek
    if turn:
        if lateral_speed is not None and abs(lateral_speed) >= crossing_speed and lateral_speed * turn < 0:
            return "pass_behind"
        side, other = ("left", "right") if turn > 0 else ("right", "left")
        return "keep_distance" if chosen.heading.endswith(other) else f"pass_{side}"
    return "slow_down" if chosen.speed == "slow" else "keep_distance"
