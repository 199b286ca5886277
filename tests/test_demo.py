"""The whole loop at CI size: dataset, tiny VLM, spatial bench, closed loop, recording, report; then reuse."""
import json

import pytest
from rerun.chunk import RrdReader

from apps.demo import QUICK, run_demo
from eval.spatial import score_predictions
from eval.results import EvaluationError, load_metrics


def test_quick_demo_runs_every_stage_and_reuses_them(tmp_path, capsys):
    out = tmp_path / "demo"
    paths = run_demo(out, quick=True, workers=1)
    printed = capsys.readouterr().out
    assert "[6/6] writing the report" in printed and "replay with:    autospatial-sim replay" in printed

    manifest = json.loads((paths["dataset"] / "manifest.json").read_text())
    assert manifest["counts"]["records"] > 0 and set(manifest["counts"]["split"]) == {"train", "test"}
    assert json.loads((paths["model"] / "autospatial_model.json").read_text())["trained"] is True

    scores = json.loads(paths["spatial scores"].read_text())
    assert scores["records"] == QUICK.bench_records
    assert len((out / "spatial" / "predictions.jsonl").read_text().splitlines()) == QUICK.bench_records
    # the stored scores are those of the saved answers against the dataset's labels
    again = score_predictions(paths["dataset"] / "labels.jsonl", out / "spatial" / "predictions.jsonl", split="test",
                              skip_missing=True)
    assert again["overall"] == scores["overall"] and again["items"] == scores["items"]

    data = load_metrics(out / "eval")
    assert [g["policy"] for g in data["aggregate"]] == ["vlm-model", "oracle", "straight"]
    vlm = [r for r in data["episodes"] if r["policy"] == "vlm-model"]
    assert vlm and all(r["metrics"]["decisions"] > 0 for r in vlm)
    assert (out / "eval" / "report.md").exists() and "vlm-model" in paths["summary"].read_text()
    steps = {s for chunk in RrdReader(paths["recording"]).stream()
             for batch in [chunk.to_record_batch()] if "step" in batch.schema.names
             for s in batch.column("step").to_pylist() if s is not None}
    assert steps and min(steps) == 0

    model_mtime = (paths["model"] / "model.safetensors").stat().st_mtime_ns
    trajectories = {p.name: p.read_bytes() for p in (out / "eval" / "trajectories").iterdir()}
    run_demo(out, quick=True, workers=1)
    again = capsys.readouterr().out
    assert f"reusing {paths['dataset']}" in again and f"reusing {paths['model']}" in again
    assert (paths["model"] / "model.safetensors").stat().st_mtime_ns == model_mtime
    assert {p.name: p.read_bytes() for p in (out / "eval" / "trajectories").iterdir()} == trajectories
    with pytest.raises(EvaluationError, match="other settings"):
        run_demo(out, quick=False, workers=1)
