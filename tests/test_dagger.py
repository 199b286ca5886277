"""DAgger's mixed driver: who drives, who labels, and the aggregated dataset's tags."""
import json

import numpy as np
import pytest

import autospatial_sim
from apps.dagger import DaggerPlan, ExpertMix
from apps.generate import generate_dataset
from autospatial_sim.rollout import RolloutHook, rollout
from labeler.dataset import load_dataset
from labeler.tools import merge_folders
from policy import make_policy


class Keep(RolloutHook):
    def __init__(self):
        self.states, self.labels, self.xy = [], [], []

    def on_act(self, observation, info, output):
        self.states.append((observation, info))
        self.labels.append(output.action)
        self.xy.append((info["robot"]["x"], info["robot"]["y"]))


def drive(policy, seed=0, scene="frontal_approach"):
    env = autospatial_sim.make_env(scene, camera=False, time_limit=8.0)
    keep = Keep()
    try:
        rollout(env, policy, seed, [keep])
    finally:
        env.close()
    return keep


def mix(beta):
    return ExpertMix(make_policy("straight", decision_period=5), make_policy("oracle"), beta=beta)


def test_beta_one_is_the_expert_beta_zero_the_learner_and_the_expert_always_labels():
    oracle = drive(make_policy("oracle"))
    expert_driven = drive(mix(1.0))
    assert np.allclose(expert_driven.xy, oracle.xy) and expert_driven.labels == oracle.labels

    learner_driven = drive(mix(0.0))
    assert np.allclose(learner_driven.xy, drive(make_policy("straight", decision_period=5)).xy)
    assert not np.allclose(learner_driven.xy[:20], oracle.xy[:20])   # other states than the expert's
    # the labels are the oracle's answers in the learner's own states, not the learner's actions
    fresh = make_policy("oracle")
    fresh.reset(seed=0)
    assert learner_driven.labels == [fresh.act(obs, info).action for obs, info in learner_driven.states]
    assert {a.heading for a in learner_driven.labels} != {"straight"}


class Who(RolloutHook):
    def __init__(self):
        self.expert_drove = []

    def on_act(self, observation, info, output):
        self.expert_drove.append(output.expert_drove)


def drivers(policy, seed):
    env = autospatial_sim.make_env("crossing", camera=False, time_limit=10.0)
    who = Who()
    try:
        rollout(env, policy, seed, [who])
    finally:
        env.close()
    return who.expert_drove


def test_a_mixed_episode_changes_driver_only_at_learner_decisions():
    mix = ExpertMix(make_policy("straight", decision_period=5), make_policy("oracle"), beta=0.5)
    first = drivers(mix, 3)
    runs = [first[k:k + 5] for k in range(0, len(first), 5)]
    assert all(len(set(run)) == 1 for run in runs)          # one driver per decision period
    assert {run[0] for run in runs} == {True, False}        # both drove in 10 decisions at beta 0.5
    assert drivers(mix, 3) == first                         # the draws follow the episode seed


def test_merge_tags_visited_records_and_refuses_clashing_ids(tmp_path):
    small = dict(episodes=1, seed=1, every=4, image_size=(64, 48), max_steps=8, progress=False)
    base = generate_dataset(["crossing"], out=tmp_path / "base", **small)
    other = generate_dataset(["frontal_approach"], out=tmp_path / "other", **small)
    merge_folders([(base, {}), (other, {"split": "train", "dagger_iteration": 1})], tmp_path / "merged")
    records, manifest = load_dataset(tmp_path / "merged")
    base_records, _ = load_dataset(base)
    assert [r.id for r in records[:len(base_records)]] == [r.id for r in base_records]
    tagged = records[len(base_records):]
    assert tagged and all(r.label["dagger_iteration"] == 1 and r.label["split"] == "train" for r in tagged)
    assert all((tmp_path / "merged" / r.label["image"]).is_file() for r in records)
    assert manifest["derived"][-1]["operation"] == "merge"
    with pytest.raises(ValueError, match="already in an earlier source"):
        merge_folders([(base, {}), (base, {})], tmp_path / "twice")


def test_plan_rejects_bad_values():
    with pytest.raises(ValueError, match="beta"):
        DaggerPlan(model="m", data="d", out="o", beta=1.5)
    with pytest.raises(ValueError, match=">= 1"):
        DaggerPlan(model="m", data="d", out="o", iterations=0)
    assert DaggerPlan(model="m", data="d", out="o", beta=0.5).beta_at(3) == 0.125
    json.dumps(DaggerPlan(model="m", data="d", out="o").__dict__)
