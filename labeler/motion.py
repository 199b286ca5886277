"""Track kinematics, movement prediction and interaction classes, vectorised over all rows.

Rows are pedestrian observations of one sequence, sorted by (track, time) with ``TrackIndex``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labeler import vocab

_EPS_T = 1e-9


@dataclass(frozen=True)
class TrackIndex:
    """Rows sorted by (track, time): ``order`` maps sorted position -> original row, and ``key``
    (track rank * span + time) makes a per-track time window one ``searchsorted``."""

    order: np.ndarray
    key: np.ndarray
    same_track_as_previous: np.ndarray

    @classmethod
    def build(cls, track: np.ndarray, time: np.ndarray) -> TrackIndex:
        order = np.lexsort((time, track))
        t_sorted = time[order]
        tr_sorted = track[order]
        _, rank = np.unique(tr_sorted, return_inverse=True)
        t0 = t_sorted.min() if len(t_sorted) else 0.0
        span = (t_sorted.max() - t0 if len(t_sorted) else 0.0) + 1e6  # far more than any window
        key = rank * span + (t_sorted - t0)
        same = np.zeros(len(order), bool)
        same[1:] = tr_sorted[1:] == tr_sorted[:-1]
        return cls(order, key, same)

    def window_start(self, seconds: float) -> np.ndarray:
        """For every sorted row, the first sorted row of its track within the last ``seconds``."""
        return np.searchsorted(self.key, self.key - seconds - _EPS_T, side="left")


def fill_velocities(index: TrackIndex, t: np.ndarray, xy: np.ndarray, v: np.ndarray,
                    max_gap_s: float) -> np.ndarray:
    """Sorted-order velocities: given ones kept, missing (NaN) ones from backward differences of
    the track (forward difference for a track's first row); a row with no neighbour within
    ``max_gap_s`` gets zero velocity."""
    t, xy, v = t[index.order], xy[index.order], v[index.order].copy()
    n = len(t)
    dt = np.zeros(n)
    dxy = np.zeros((n, 2))
    dt[1:] = t[1:] - t[:-1]
    dxy[1:] = xy[1:] - xy[:-1]
    back_ok = index.same_track_as_previous & (dt > 0) & (dt <= max_gap_s)
    with np.errstate(divide="ignore", invalid="ignore"):
        backward = dxy / dt[:, None]
    derived = np.zeros((n, 2))
    derived[back_ok] = backward[back_ok]
    # Rows without a usable predecessor borrow the forward difference of their successor.
    fwd_ok = np.zeros(n, bool)
    fwd_ok[:-1] = back_ok[1:] & ~back_ok[:-1]
    derived[:-1][fwd_ok[:-1]] = backward[1:][fwd_ok[:-1]]
    missing = np.isnan(v).any(axis=1)
    v[missing] = derived[missing]
    return v


def smooth(values: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Trailing mean of sorted-order ``values`` (N, 2) over rows ``start[i] .. i``."""
    csum = np.zeros((len(values) + 1, values.shape[1]))
    np.cumsum(values, axis=0, out=csum[1:])
    idx = np.arange(len(values))
    return (csum[idx + 1] - csum[start]) / (idx + 1 - start)[:, None]


def predict(v_start: np.ndarray, v_end: np.ndarray, stationary_speed: float,
            turn_angle_deg: float) -> np.ndarray:
    """Movement prediction codes (indices of ``vocab.PREDICTIONS``) from the smoothed velocity
    at the start and at the end (now) of the window:

    - not moving now: "stopping" if it was moving at the window start, else "remains stationary";
    - moving now but not at the start: "started moving";
    - moving at both ends: heading change (counter-clockwise positive) >= +turn angle is
      "turning left", <= -turn angle "turning right", else "continues moving".
    """
    s0 = np.hypot(v_start[:, 0], v_start[:, 1])
    s1 = np.hypot(v_end[:, 0], v_end[:, 1])
    moving0, moving1 = s0 >= stationary_speed, s1 >= stationary_speed
    turn = np.arctan2(v_end[:, 1], v_end[:, 0]) - np.arctan2(v_start[:, 1], v_start[:, 0])
    turn = np.degrees((turn + np.pi) % (2 * np.pi) - np.pi)
    out = np.full(len(s0), vocab.CONTINUES_MOVING, np.int64)
    out[moving1 & moving0 & (turn >= turn_angle_deg)] = vocab.TURNING_LEFT
    out[moving1 & moving0 & (turn <= -turn_angle_deg)] = vocab.TURNING_RIGHT
    out[moving1 & ~moving0] = vocab.STARTED_MOVING
    out[~moving1 & moving0] = vocab.STOPPING
    out[~moving1 & ~moving0] = vocab.REMAINS_STATIONARY
    return out


def interact(position: np.ndarray, velocity: np.ndarray, robot_velocity: np.ndarray,
             horizon_s: float, conflict_m: float, pass_by_m: float,
             crossing_min_lateral_speed: float, crossing_max_ahead_m: float) -> np.ndarray:
    """Interaction codes (indices of ``vocab.INTERACTIONS``), robot frame, constant velocities.

    ``position``: pedestrian relative to the robot centre; ``velocity``: the pedestrian's own
    ground velocity; ``robot_velocity``: the robot's (N, 2) velocity in its frame. In priority:

    1. trajectory conflict: closest approach within the horizon < ``conflict_m``;
    2. crossing: the pedestrian reaches the robot's forward line (y = 0) within the horizon,
       moving sideways at >= ``crossing_min_lateral_speed``, at a point still ahead of the robot
       (at most ``crossing_max_ahead_m``); moving towards -y (east) is west-to-east;
    3. pass-by: approaching now, reaching its closest approach within the horizon, and that
       approach < ``pass_by_m``;
    4. no risk.
    """
    rel_v = velocity - robot_velocity
    speed2 = (rel_v**2).sum(axis=1)
    closing = -(position * rel_v).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_closest = np.where(speed2 > 1e-12, closing / speed2, 0.0)
    t_star = np.clip(t_closest, 0.0, horizon_s)
    closest = np.hypot(position[:, 0] + rel_v[:, 0] * t_star, position[:, 1] + rel_v[:, 1] * t_star)

    vy = velocity[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cross = np.where(np.abs(vy) > 1e-12, -position[:, 1] / vy, np.inf)
    ahead_at_cross = position[:, 0] + rel_v[:, 0] * np.where(np.isfinite(t_cross), t_cross, 0.0)
    crossing = ((np.abs(vy) >= crossing_min_lateral_speed) & (t_cross > 0) & (t_cross <= horizon_s)
                & (ahead_at_cross > 0) & (ahead_at_cross <= crossing_max_ahead_m))

    out = np.full(len(position), vocab.NO_RISK, np.int64)
    out[(closing > 0) & (t_closest <= horizon_s) & (closest < pass_by_m)] = vocab.PASS_BY
    out[crossing & (vy > 0)] = vocab.CROSSING_EAST_TO_WEST
    out[crossing & (vy < 0)] = vocab.CROSSING_WEST_TO_EAST
    out[closest < conflict_m] = vocab.TRAJECTORY_CONFLICT
    return out
