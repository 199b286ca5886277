"""The whole loop at CI size: dataset, tiny VLM, spatial bench, closed loop, recording, report; then reuse."""
import dataclasses
import json

import pytest
import torch
from rerun.chunk import RrdReader

from apps.dagger import pooled_metrics
from apps.demo import QUICK, run_demo
from autospatial_common.run_record import ResumeRefused
from eval.metrics.spatial_score import score_predictions
from eval.results import load_metrics
from labeler.dataset import load_dataset
from policy.models.tiny import read_marker
from tests.support import load_bench


@pytest.mark.slow
def test_quick_demo_runs_every_stage_and_reuses_them(tmp_path, capsys):
    out = tmp_path / "demo"
    paths = run_demo(out, quick=True, workers=1)
    printed = capsys.readouterr().out
    assert "[11/14] average of iterations 1-2: their weights averaged" in printed
    assert "[13/14] spatial benchmark of the final model" in printed
    assert ("[14/14] recording one episode of the final model" in printed
            and "replay with:    autospatial-sim replay" in printed)
    # the table of every stage's wall and CPU time, at the end
    table = printed.split("Time per stage (wall clock; CPU: user + system of the demo and its workers):\n")[1]
    rows = table.split("\n\n")[0].splitlines()
    assert rows[0].split() == ["stage", "wall", "CPU"] and len(rows) == 1 + 14 + 1 and rows[-1].startswith("total")
    assert rows[2].startswith("  2. training the tiny VLM")
    # the run's record: its plan, every stage with its wall time; the DAgger folder has its own
    record = json.loads((out / "run.json").read_text())
    assert record["command"] == "demo" and record["status"] == "finished" and record["options"]["quick"] is True
    assert [stage["name"] for stage in record["timing"]["stages"]][10].startswith("average of iterations 1-2")
    assert len(record["timing"]["stages"]) == 14 and record["timing"]["wall_s"] > 0
    held = json.loads((out / "dagger" / "run.json").read_text())
    assert held["command"] == "dagger" and held["status"] == "finished"
    assert [s["name"] for s in held["timing"]["stages"]] == [s["name"] for s in record["timing"]["stages"][3:12]]

    manifest = json.loads((paths["dataset"] / "manifest.json").read_text())
    assert manifest["counts"]["records"] > 0 and set(manifest["counts"]["split"]) == {"train", "test"}
    # the test side is the episodes generated after the training ones, in every scene
    sides = {(r.label["episode"], r.label["split"]) for r in load_dataset(paths["dataset"])[0]}
    assert sides == {(f"{scene}-s0-e{i}", "train" if i < QUICK.data_episodes else "test")
                     for scene in QUICK.data_scenes for i in range(QUICK.data_episodes + QUICK.test_episodes)}
    assert json.loads((paths["model"] / "autospatial_model.json").read_text())["trained"] is True

    scores = json.loads(paths["spatial scores"].read_text())
    assert scores["records"] == QUICK.bench_records
    assert len((out / "spatial" / "predictions.jsonl").read_text().splitlines()) == QUICK.bench_records
    # the stored scores are those of the saved answers against the dataset's labels
    rescored = score_predictions(paths["dataset"] / "labels.jsonl", out / "spatial" / "predictions.jsonl",
                                 split="test", skip_missing=True)
    assert rescored["overall"] == scores["overall"] and rescored["items"] == scores["items"]

    # the final model is the average of the two iterations' weights, evaluated like them
    curve = json.loads((out / "dagger" / "curve.json").read_text())
    dagger = out / "dagger"
    assert curve["final"] == "average" and curve["rule"] == "average"
    assert paths["final model"] == dagger / "average" / "model"
    assert read_marker(paths["final model"])["averaged_from"] == [str(dagger / f"iter{i}" / "model") for i in (1, 2)]
    assert all(r.get("validation") is None for r in curve["rows"]) and not (dagger / "iter0" / "validation").exists()
    final_eval = dagger / "average" / "eval"
    data = load_metrics(final_eval)
    assert [g["policy"] for g in data["aggregate"]] == ["vlm-model", "oracle", "straight"]
    assert curve["rows"][3]["success"] == pooled_metrics(data, "vlm-model")["success"]
    vlm = [r for r in data["episodes"] if r["policy"] == "vlm-model"]
    assert vlm and all(r["metrics"]["decisions"] > 0 for r in vlm)
    assert (final_eval / "report.md").exists() and "DAgger iteration 1" in paths["summary"].read_text()
    assert "VLM, average of the DAgger iterations' weights **(final model)**" in paths["summary"].read_text()
    assert "| average (final) |" in (dagger / "curve.md").read_text()
    assert "The final model is the average of the iterations' weights" in paths["summary"].read_text()
    assert f"bench/bench_closed_loop.py --demo {out}" in paths["summary"].read_text()
    assert (f"Trained with torch {torch.__version__}, CPU {torch.backends.cpu.get_cpu_capability()}. "
            in paths["summary"].read_text())   # the kernel path the weights repeat on
    # the final model answered the same test records, scored as the first model's were
    final_scores = json.loads(paths["final spatial scores"].read_text())
    rescored = score_predictions(paths["dataset"] / "labels.jsonl", out / "spatial-final" / "predictions.jsonl",
                                 split="test", skip_missing=True)
    assert final_scores["records"] == QUICK.bench_records and rescored["items"] == final_scores["items"]
    assert f"- final model: overall {final_scores['overall']:.3f}" in paths["summary"].read_text()
    # DAgger: the model's own states, labelled by the oracle, joined the data it retrains on
    assert [r["run"] for r in curve["rows"]] == ["iter0", "iter1", "iter2", "average", "control"]
    assert curve["rows"][2]["steps"] > curve["rows"][1]["steps"] > curve["rows"][0]["steps"]
    assert curve["rows"][3]["steps"] == curve["rows"][2]["steps"]   # the average trains no step of its own
    assert (out / "dagger" / "curve.png").stat().st_size > 0
    visited, _ = load_dataset(out / "dagger" / "iter1" / "visited")
    aggregated, _ = load_dataset(out / "dagger" / "iter1" / "data")
    # the evaluated scene's episodes, then the rehearsed data scene's (QUICK: crossing), never evaluated
    assert {r.id.split("-s")[0] for r in visited} == {"dagger1-frontal_approach", "dagger1-crossing"}
    assert {r["scene"] for r in load_metrics(final_eval)["episodes"]} == {"frontal_approach"}
    tagged = [r for r in aggregated if r.label.get("dagger_iteration") == 1]
    assert [r.id for r in tagged] == [r.id for r in visited] and all(r.label["split"] == "train" for r in tagged)
    assert all("goal" in r.llava["conversations"][2]["value"] for r in visited)
    steps = {s for chunk in RrdReader(paths["recording"]).stream()
             for batch in [chunk.to_record_batch()] if "step" in batch.schema.names
             for s in batch.column("step").to_pylist() if s is not None}
    assert steps and min(steps) == 0
    assert [p.name for p in (out / "recordings").iterdir()] == ["vlm-average-frontal_approach-s1000.rrd"]

    # teacher-forced action agreement (bench/bench_action_agreement.py) counts every test record with
    # a round 2 once, in the group its oracle reason and action give (the module as that test loads it)
    bench = load_bench("bench_action_agreement")

    test_labels = [r.label for r in load_dataset(paths["dataset"])[0] if r.label["split"] == "test"]
    found = bench.agreement(paths["model"], paths["dataset"])
    assert sum(n for _, n in found.values()) == len(test_labels)
    for group, (hits, n) in found.items():
        assert 0 <= hits <= n == sum(bench.group_of(label) == group for label in test_labels)

    model_mtime = (paths["model"] / "model.safetensors").stat().st_mtime_ns
    trajectories = {p.name: p.read_bytes() for p in (final_eval / "trajectories").iterdir()}
    run_demo(out, quick=True, workers=1)
    again = capsys.readouterr().out
    assert f"reusing {paths['dataset']}" in again and f"reusing {paths['model']}" in again
    assert (paths["model"] / "model.safetensors").stat().st_mtime_ns == model_mtime
    assert {p.name: p.read_bytes() for p in (final_eval / "trajectories").iterdir()} == trajectories
    assert "reusing" in again.split("iteration 1: the model drives")[1].split("\n")[1]
    with pytest.raises(ResumeRefused, match="other settings"):
        run_demo(out, quick=False, workers=1)
    with pytest.raises(ResumeRefused, match="seed differs"):   # another seed is another run
        run_demo(out, quick=True, workers=1, seed=QUICK.seed + 1)

    # More iterations extend the run in the same folder: iterations 1-2 are kept, iteration 3
    # added, the average taken again over the three, and the control arm trained again for the
    # new compute.
    from apps.dagger import DaggerPlan, run_dagger, select_final

    fields = {f.name for f in dataclasses.fields(DaggerPlan)}   # the record also holds derived settings
    held = {k: v for k, v in json.loads((dagger / "run.json").read_text())["options"].items() if k in fields}
    iter2 = (dagger / "iter2" / "model" / "model.safetensors").stat().st_mtime_ns
    control_steps = curve["rows"][4]["steps"] - curve["rows"][0]["steps"]
    extended = run_dagger(DaggerPlan(**{**held, "iterations": 3}))
    assert [r["run"] for r in extended["rows"]] == ["iter0", "iter1", "iter2", "iter3", "average", "control"]
    assert (dagger / "iter2" / "model" / "model.safetensors").stat().st_mtime_ns == iter2
    printed = capsys.readouterr().out
    assert "the control arm was trained for another compute" in printed
    assert "averages other iterations; averaging iterations 1-3 again" in printed
    assert read_marker(dagger / "average" / "model")["averaged_from"][-1] == str(dagger / "iter3" / "model")
    averaged = load_metrics(dagger / "average" / "eval")      # evaluated anew, not the old average's episodes
    assert extended["rows"][4]["success"] == pooled_metrics(averaged, "vlm-model")["success"]
    retrained = extended["rows"][5]["steps"] - extended["rows"][0]["steps"]
    assert retrained > control_steps and json.loads((dagger / "run.json").read_text())["options"]["iterations"] == 3
    # Another rule and validation seeds reuse every model and evaluation: every model, the average
    # included, drives the validation seeds, and the best of them is the final model.
    chosen = run_dagger(DaggerPlan(**{**held, "iterations": 3, "final": "validation", "validation_episodes": 1}))
    printed = capsys.readouterr().out
    assert "averaging" not in printed and f"reusing {dagger / 'average' / 'model'}" in printed
    assert all(r["validation"]["episodes"] == 1 for r in chosen["rows"] if r["run"] != "control")
    validation = load_metrics(dagger / "average" / "validation")
    assert ({r["seed"] for r in validation["episodes"]} == {2000}
            and validation["config"]["policy_names"] == ["vlm-model"])
    assert chosen["final"] == select_final(chosen["rows"], "validation")
    assert chosen["final_model"] == (paths["model"] if chosen["final"] == "iter0"
                                     else dagger / chosen["final"] / "model")
    # every retraining, the control arm's too, continues at the plan's share of the start's learning rate
    start_lr = json.loads((paths["model"] / "autospatial_model.json").read_text())["options"]["lr"]
    for model in (dagger / "iter1" / "model", dagger / "iter3" / "model", dagger / "control" / "model"):
        lr = json.loads((model / "autospatial_model.json").read_text())["options"]["lr"]
        assert lr == pytest.approx(DaggerPlan.lr_scale * start_lr)
    with pytest.raises(ValueError, match="beta differ"):
        run_dagger(DaggerPlan(**{**held, "beta": 0.25}))


def test_a_suite_scenes_recording_lies_beside_the_others_named_as_its_episodes_are(tmp_path, tiny_model):
    from apps.demo import record_one

    plan = dataclasses.replace(QUICK, eval_scenes=("francis2023/frontal_approach",), time_limit=1.0)
    path = record_one(tmp_path, tiny_model, "average", plan)
    # "francis2023/frontal_approach" would otherwise make a folder recordings/vlm-average-francis2023/
    assert path == tmp_path / "recordings" / f"vlm-average-francis2023-frontal_approach-s{plan.eval_seed}.rrd"
    assert [p.name for p in (tmp_path / "recordings").iterdir()] == [path.name] and path.stat().st_size > 0
