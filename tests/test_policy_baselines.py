import numpy as np
import pytest

import autospatial_sim
from policy import POLICY_SPECS, make_policy
from policy.actions import Action
from policy.base import Decision, Policy
from autospatial_sim import load_scene
from policy.baselines import OraclePolicy, nearest_action
from policy.controller import ActionController, RobotLimits
from policy.groundtruth import frame_truth


def run_episode(scene, spec, seed, **kwargs):
    env = autospatial_sim.make_env(scene, camera=False)
    try:
        obs, info = env.reset(seed=seed)
        policy = make_policy(spec, **kwargs)
        policy.reset(seed)
        outputs = []
        while True:
            out = policy.act(obs, info)
            outputs.append(out)
            assert env.action_space.contains(out.command)
            obs, _, terminated, truncated, info = env.step(out.command)
            if terminated or truncated:
                return info["events"], outputs
    finally:
        env.close()


class Counting(Policy):
    """Turns left on its first decision, right on the next, ...; counts decisions."""

    name = "counting"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.calls = 0

    def decide(self, observation, info):
        self.calls += 1
        return Decision(Action("left" if self.calls % 2 else "right", "slow"), text=f"call {self.calls}")


def test_decision_period_holds_the_action_between_decisions():
    policy = Counting(decision_period=3)
    obs = {"velocity": np.zeros(2, np.float32)}
    info = {"dt": 0.2, "robot": {"max_speed": 1.0, "max_angular_speed": 1.0, "max_accel": 10.0,
                                 "max_angular_accel": 10.0}}
    outs = [policy.act(obs, info) for _ in range(7)]
    assert [o.decided for o in outs] == [True, False, False, True, False, False, True]
    assert [o.text for o in outs] == ["call 1"] * 3 + ["call 2"] * 3 + ["call 3"]
    assert [o.action.heading for o in outs[:4]] == ["left", "left", "left", "right"]
    assert all(o.decision_time_s == 0.0 for o in outs if not o.decided)
    assert policy.limits.v_max == 1.0  # taken from info["robot"]
    policy.reset()
    assert policy.act(obs, info).decided and policy.calls == 4
    with pytest.raises(ValueError, match="decision_period"):
        Counting(decision_period=0)


def test_oracle_reaches_the_goal_on_an_easy_scene():
    events, outputs = run_episode("crossing", "oracle", 1)
    assert events["goal_reached"] and not events["collision"]
    assert all(o.text == o.action.phrase() and o.parts["final_action"] == o.text for o in outputs)


def test_straight_collides_in_frontal_approach_and_oracle_avoids():
    events, outputs = run_episode("frontal_approach", "straight", 0)
    assert events["collision"]
    assert {o.action.heading for o in outputs} <= {"straight", "slightly_left", "slightly_right"}
    events, _ = run_episode("frontal_approach", "oracle", 0)
    assert events["goal_reached"] and not events["collision"]


def test_social_force_robot_moves_to_the_goal_and_reports_vocabulary_actions():
    events, outputs = run_episode("walking_group", "sfm", 0)
    assert events["goal_reached"]
    # the reported action is the vocabulary action nearest to the command the forces gave
    controller = ActionController(RobotLimits.from_robot_info(load_scene("walking_group").robot.limits.to_info()))
    assert all(o.action == nearest_action(o.command, controller) for o in outputs)
    assert len({o.action for o in outputs}) > 1    # it does turn and slow down, not one fixed action


def test_oracle_prefers_swerving_over_a_head_on_collision():
    info = {"robot": {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 1.0, "omega": 0.0, "radius": 0.3, "goal": [10.0, 0.0],
                      "goal_tolerance": 0.5},
            "pedestrians": [{"position": [3.0, 0.0], "velocity": [-1.2, 0.0], "radius": 0.3}],
            "walls": []}
    obs = {"goal": np.array([10.0, 0.0]), "velocity": np.array([1.0, 0.0])}
    oracle = OraclePolicy()
    action = oracle.decide(obs, info).action
    assert action.heading != "straight" or action.speed == "stop"
    info["pedestrians"] = []
    assert oracle.decide(obs, info).action == Action("straight", "normal")


def test_frame_truth_moves_walls_into_the_robot_frame():
    info = {"robot": {"x": 1.0, "y": 2.0, "yaw": np.pi / 2, "goal": [1.0, 5.0]}, "pedestrians": [],
            "walls": [[0.0, 4.0, 2.0, 4.0]]}
    truth = frame_truth({}, info)
    assert truth.goal == pytest.approx([3.0, 0.0])
    assert truth.walls[0] == pytest.approx([2.0, 1.0, 2.0, -1.0])


def test_make_policy_specs_and_errors():
    assert POLICY_SPECS == ("oracle", "straight", "sfm", "vlm:MODEL_DIR")
    assert make_policy("oracle").name == "oracle" and make_policy("SFM").name == "sfm"
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("random")
    with pytest.raises(ValueError, match="needs a model folder"):
        make_policy("vlm:")
    with pytest.raises(FileNotFoundError, match="not a model folder"):
        make_policy("vlm:/nonexistent/model")
