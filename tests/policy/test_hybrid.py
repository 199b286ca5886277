"""Fast-slow control (policy/hybrid.py): the slow intent, the fast planner that tracks it every
step, the safety shield, and their specs."""
import numpy as np
import pytest

from autospatial_sim.latency import parse_latency
from policy import make_policy
from policy.actions import Action
from policy.hybrid import HybridConfig
from tests.latency_support import Outputs, alone_and_together, run


def test_the_shield_vetoes_a_command_into_a_person():
    # a slow policy that drives straight at everyone, its intent forced on the planner; the
    # shield is what stands between it and the person walking towards the robot
    forced = dict(track="action", intent_heading_weight=1e3, intent_speed_weight=1e3)
    shielded = make_policy("hybrid:straight", **forced, shield_ttc_s=2.0)
    blind = make_policy("hybrid:straight", **forced, shield_ttc_s=1e-6)
    straight, _ = run(make_policy("straight"), "1", scene="frontal_approach", seed=1, time_limit=12.0)
    assert straight.outcome == "collision"
    unshielded, _ = run(blind, "1", scene="frontal_approach", seed=1, time_limit=12.0)
    assert unshielded.outcome == "collision"
    keep = Outputs()
    result, rows = run(shielded, "1", scene="frontal_approach", seed=1, time_limit=12.0, hooks=[keep])
    assert result.outcome != "collision"
    vetoed = [o for o in keep.outputs if o.layer == "shield"]
    assert vetoed and all(o.action.speed in ("slow", "stop") or o.action.heading != "straight" for o in vetoed)
    assert {r.get("layer") for r in rows[1:]} >= {"shield", "slow"}
    from eval.metrics.episode import async_metrics

    counts = async_metrics(rows[1:])
    assert counts["shield_interventions"] == len(vetoed) and counts["slow_layer_fraction"] > 0


def test_a_shield_veto_is_a_slower_or_stopped_command_when_the_person_is_close_ahead():
    hybrid = make_policy("fast")
    info = {"t": 0.0, "dt": 0.2, "robot": {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 1.0, "omega": 0.0, "radius": 0.3,
                                          "goal": [10.0, 0.0], "goal_tolerance": 0.5},
            "pedestrians": [{"id": 1, "position": [1.6, 0.0], "velocity": [-1.0, 0.0], "radius": 0.3}], "walls": []}
    observation = {"goal": np.array([10.0, 0.0]), "velocity": np.array([1.0, 0.0])}
    hybrid.reset(seed=0)
    hybrid.due(observation, info)
    assert hybrid.shielded(observation, info, Action("straight", "normal")) != Action("straight", "normal")
    far = {**info, "pedestrians": [{**info["pedestrians"][0], "position": [9.0, 3.0], "velocity": [0.0, 0.0]}]}
    assert hybrid.shielded(observation, far, Action("straight", "normal")) == Action("straight", "normal")


def test_the_slow_intent_picks_the_side_and_fades_with_its_age():
    # a person standing 3 m ahead on the robot's path: the planner alone swerves right (keep-right);
    # an intent to pass on the left turns it left; the same intent 30 s old no longer does
    from policy.hybrid import Intent

    hybrid = make_policy("fast")
    info = {"t": 30.0, "dt": 0.2, "robot": {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 1.0, "omega": 0.0, "radius": 0.3,
                                           "goal": [10.0, 0.0], "goal_tolerance": 0.5},
            "pedestrians": [{"id": 1, "position": [3.0, 0.0], "velocity": [0.0, 0.0], "radius": 0.3}], "walls": []}
    observation = {"goal": np.array([10.0, 0.0]), "velocity": np.array([1.0, 0.0])}
    hybrid.reset(seed=0)
    hybrid.due(observation, info)

    def plan(intent):
        hybrid.fast.reset(seed=0)
        return hybrid.fast.plan(observation, info, intent)[0].action.heading

    assert plan(None).endswith("right")
    left = Action("slightly_left", "normal")
    assert plan(Intent(left, left.phrase(), offset=-1, observed_t=30.0)).endswith("left")
    assert plan(Intent(left, left.phrase(), offset=-1, observed_t=0.0)).endswith("right")
    assert plan(Intent(left, left.phrase(), offset=None, observed_t=30.0)).endswith("right")   # unparseable


def test_a_social_intent_widens_the_planners_margin_to_people_and_only_to_people():
    # a person standing 4 m ahead, 1.3 m to the left: 0.7 m of surface clearance on the straight
    # way, above the planner's comfort (0.6), so the planner alone heads straight for the goal; a
    # fresh social intent (slow down: the slow policy saw someone) asks 0.4 m more and the plan
    # keeps away from that person; a wall at the same place asks nothing more
    from policy.hybrid import Intent

    person = {"id": 1, "position": [4.0, 1.3], "velocity": [0.0, 0.0], "radius": 0.3}
    info = {"t": 10.0, "dt": 0.2, "robot": {"x": 0.0, "y": 0.0, "yaw": 0.0, "v": 1.0, "omega": 0.0, "radius": 0.3,
                                           "goal": [10.0, 0.0], "goal_tolerance": 0.5},
            "pedestrians": [person], "walls": []}
    observation = {"goal": np.array([10.0, 0.0]), "velocity": np.array([1.0, 0.0])}
    slow, ahead = Action("straight", "slow"), Action("straight", "normal")

    def plan(intent, margin=0.4, state=info):
        hybrid = make_policy("fast", intent_margin_m=margin)
        hybrid.reset(seed=0)
        hybrid.due(observation, state)
        return hybrid.fast.plan(observation, state, intent)[0].action

    social = Intent(slow, slow.phrase(), offset=0, observed_t=10.0)
    assert plan(None) == ahead
    assert plan(social) != ahead
    assert plan(social, margin=0.0) == ahead                                            # off
    assert plan(Intent(ahead, ahead.phrase(), offset=0, observed_t=10.0)) == ahead      # not a social intent
    assert plan(Intent(slow, slow.phrase(), offset=0, observed_t=-60.0)) == ahead       # 70 s old: faded
    wall = {**info, "pedestrians": [], "walls": [[3.0, 1.3 - 0.3, 5.0, 1.3 - 0.3]]}
    assert plan(None, state=wall) == ahead and plan(social, state=wall) == ahead


def test_the_fast_layer_commands_while_the_slow_answer_is_in_flight():
    keep = Outputs()
    result, rows = run(make_policy("hybrid:oracle"), ("2", "stop"), scene="crossing", time_limit=20.0, hooks=[keep])
    waiting = [o for o in keep.outputs if o.waiting]
    assert len(waiting) > 0.7 * len(keep.outputs)             # the slow answers take 10 steps each
    assert any(np.any(o.command) for o in waiting)            # and the robot still moves: the fast layer drives
    assert result.outcome == "goal"
    assert {"layer", "waiting", "age_s"} <= set(rows[5])


def test_hybrid_lanes_keep_their_own_planner_state_in_lockstep(tiny_model):
    policy = make_policy(f"hybrid:vlm:{tiny_model}", decision_period=3, max_new_tokens=6)
    alone, together = alone_and_together(policy, [("crossing", 0), ("frontal_approach", 1)], parse_latency("0.6"))
    assert together == alone
    assert policy.batches() and not make_policy("hybrid:oracle").batches()


def test_hybrid_specs_and_their_errors():
    assert make_policy("fast").name == "fast" and make_policy("hybrid:sfm").name == "hybrid:sfm"
    assert make_policy("hybrid:oracle", shield_ttc_s=0.5).config.shield_ttc_s == 0.5
    for bad, says in (("hybrid:", "needs its slow policy"), ("hybrid:fast", "another fast layer"),
                      ("fast:x", "takes no argument")):
        with pytest.raises(ValueError, match=says):
            make_policy(bad)
    with pytest.raises(ValueError, match="shield_ttc_s"):
        HybridConfig(shield_ttc_s=0.0)
