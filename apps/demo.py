"""`autospatial-sim demo`: the whole loop at small scale on the embedded default (minutes on a
2-core CPU, docs/RESULTS.md gives the time; --quick is the CI size).

    OUT/data/            a small simulated spatial VQA dataset (the oracle driving with DART noise),
                         split train/test by episode: the test side is episodes of every scene of
                         their own, generated after the training episodes
    OUT/model/           the tiny VLM trained on it with `train`'s defaults (reused when already trained)
    OUT/spatial/         its answers to the test records and their keyword scores
    OUT/spatial-final/   the same for the final model (does the driving data keep the spatial answers?)
    OUT/dagger/          closed-loop data aggregation (`autospatial-sim dagger`): the model drives,
                         the oracle labels its states, retrain, evaluate on held-out seeds beside the
                         oracle and straight; the average of the iterations' weights, which is the
                         final model; the control arm; curve.md / curve.png
    OUT/recordings/      one episode of the final model for Rerun
    OUT/demo.md          where everything is, with the headline numbers
    OUT/run.json         the plan, the versions and every stage's wall time

Each stage skips what a previous run of the same plan in OUT already finished.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from apps.stages import Stages
from autospatial_common.files import write_json
from autospatial_common.pool import kept_workers
from autospatial_common.run_record import RUN_FILE, RUN_ONLY, RunRecord, check_resume, discard_output

if TYPE_CHECKING:
    from apps.dagger import DaggerPlan


@dataclass(frozen=True)
class DemoPlan:
    """Sizes of every stage."""

    data_scenes: tuple[str, ...]
    data_episodes: int                # training episodes per scene
    label_every: int
    # held-out episodes per scene for the spatial score, generated after the training ones, so every
    # scene is on the test side (a split by fraction draws a few episodes and can miss whole scenes)
    test_episodes: int
    epochs: float | None              # None: train's default (7 for the tiny model)
    # test records the spatial benchmark answers (None: the whole test split; its first records come
    # from a few episodes, so a part of the split is not a measurement of it)
    bench_records: int | None
    eval_scenes: tuple[str, ...]      # DAgger visits and evaluates these
    eval_episodes: int                # held-out seeds per scene
    time_limit: float | None          # seconds per episode (None: each scene's own)
    image_size: tuple[int, int] = (160, 120)  # training images: the tiny model reads them at 96 px
    data_noise: float = 0.0           # DART: share of the oracle's decision periods driven off course
                                      # (generate --noise)
    # None: train's default (4 for the tiny model: one in 4 records without a marked pedestrian and with
    # the goal ahead; every one with the goal beside, out of view or behind, policy.train.data.goal_off_course)
    downsample_empty: int | None = None
    dagger_iterations: int = 1
    dagger_episodes: int = 3          # visited episodes per scene and iteration
    # visited episodes per iteration in each data scene DAgger does not evaluate (DaggerPlan.rehearse)
    dagger_rehearse_episodes: int = 0
    dagger_epochs: float = 1.0        # retraining passes over the aggregated data
    eval_seed: int = 1000             # held-out seeds: never used by generate or the visits
    # per scene, on seeds of their own: every model drives them (apps.dagger); the final model is the
    # average of the iterations' weights either way
    validation_episodes: int = 0
    seed: int = 0
    # a named suite (eval/suites.py): the data's and the visits' env seeds from its training range,
    # which the held-out seeds of `evaluate --suite` never meet (generate / dagger --suite)
    suite: str | None = None
    dagger_control: bool = True       # DaggerPlan.control
    # what the robot perceives in every stage (autospatial_sim.perception): the generated images'
    # boxes, the visits and the evaluations; the labels' pedestrians with a noisy one (apps.generate)
    perception: str = "gt"
    labels_from: str = "gt"


# the full demo; `train` runs with its defaults. Three DAgger iterations of 9 visited episodes per
# scene at half an epoch each: fewer visited episodes do not beat the control arm, which spends the
# same steps on more epochs of the starting data (docs/RESULTS.md, bench/bench_closed_loop.py).
# The final model is the average of the three iterations' weights (apps/dagger.py), steadier and
# cheaper than a pick on validation seeds.
# Five data scenes: dense_crowd is left out. Its crowded frames cost a third of the training time
# and teach nothing the closed-loop scenes (one to three pedestrians) need.
FULL = DemoPlan(data_scenes=("crossing", "overtaking", "standing_group", "walking_group", "frontal_approach"),
                data_episodes=7, label_every=2, test_episodes=3, epochs=None, bench_records=None,
                eval_scenes=("crossing", "overtaking", "frontal_approach"), eval_episodes=3, time_limit=None,
                data_noise=0.3, dagger_iterations=3, dagger_episodes=9, dagger_epochs=0.5, dagger_rehearse_episodes=2)
# two iterations: the quick demo averages them as the full one does
QUICK = DemoPlan(data_scenes=("crossing", "frontal_approach"), data_episodes=1, label_every=10, test_episodes=1,
                 epochs=1.0, bench_records=4, eval_scenes=("frontal_approach",), eval_episodes=1, time_limit=4.0,
                 downsample_empty=1, dagger_iterations=2, dagger_episodes=1, dagger_epochs=0.5,
                 dagger_rehearse_episodes=1)


# `demo --suite NAME`: one model across a whole suite (issue 38; docs/RESULTS.md "Across the suite"),
# sized for the 90-minute budget on 2 cores (30 minutes on an idle one). Eight oracle episodes per
# scene with DART noise, labelled every 3rd step (two and four gave the model too few of the
# decisions next to walls and people: docs/RESULTS.md "Across the suite"); two DAgger iterations
# of two visited episodes per scene; every scene is visited and evaluated (nothing to rehearse);
# one held-out seed per scene and model during the run, from the suite's held-out default (0),
# where the benchmark (bench/bench_suite_vlm.py) scores more. No control arm: it costs a training
# and an evaluation and answers a question the 3-scene demo has.
SUITE_SIZES = dict(data_episodes=8, label_every=3, test_episodes=1, epochs=None, bench_records=400, eval_episodes=1,
                   time_limit=None, data_noise=0.3, dagger_iterations=2, dagger_episodes=2, dagger_epochs=0.5,
                   dagger_rehearse_episodes=0, eval_seed=0, dagger_control=False)
# the CI size: two of the suite's scenes, short episodes
SUITE_QUICK_SIZES = dict(data_episodes=1, label_every=10, test_episodes=1, epochs=1.0, bench_records=4,
                         eval_episodes=1, time_limit=4.0, downsample_empty=1, dagger_iterations=2, dagger_episodes=1,
                         dagger_epochs=0.5, dagger_rehearse_episodes=0, eval_seed=0, dagger_control=False)


def suite_plan(name: str, quick: bool) -> DemoPlan:
    """The plan of `demo --suite NAME` (``quick``: its first and last scenes only)."""
    from eval.suites import suite_scenes

    scenes = tuple(suite_scenes(name))
    if quick:
        scenes = tuple(dict.fromkeys((scenes[0], scenes[-1])))
    return DemoPlan(data_scenes=scenes, eval_scenes=scenes, suite=name,
                    **(SUITE_QUICK_SIZES if quick else SUITE_SIZES))


def start_record(out: Path, plan: DemoPlan, **run_options: Any) -> RunRecord:
    """The demo's record, written into ``out`` once the record there (if any) has the same plan
    (check_resume: a refusal, exit 2, leaves the folder as it was). ``run_options`` (quick,
    workers, retrain) are recorded, not compared: the plan holds what they decide."""
    from autospatial_sim.perception import PERCEPTION_RECORD_DEFAULTS, perception_record

    run = RunRecord("demo", {**asdict(plan), **perception_record(plan.perception), **run_options, "out": str(out)},
                    unchecked=(*RUN_ONLY, *run_options))
    # demo-plan.json: where earlier versions kept the plan
    check_resume(out, run, legacy="demo-plan.json", defaults=PERCEPTION_RECORD_DEFAULTS)
    out.mkdir(parents=True, exist_ok=True)
    run.write(out)
    return run


def make_dataset(out: Path, plan: DemoPlan, workers: int) -> Path:
    """Generate the dataset and tag a train/test split: the last ``plan.test_episodes`` episodes of
    each scene are the test side (an episode's seed depends on its index alone, so the training
    episodes are those a run of ``plan.data_episodes`` would make)."""
    from apps.generate import episode_name, generate_dataset
    from labeler.tools import split_folder

    data = out / "data"
    if (data / "manifest.json").exists():
        print(f"      reusing {data}")
        return data
    raw = out / "data-unsplit"
    shutil.rmtree(raw, ignore_errors=True)
    total = plan.data_episodes + plan.test_episodes
    generate_dataset(list(plan.data_scenes), total, plan.seed, raw, workers=workers,
                     every=plan.label_every, image_size=plan.image_size, noise=plan.data_noise,
                     train_seeds=plan.suite is not None, perception=plan.perception, labels_from=plan.labels_from)
    held_out = {episode_name(scene, plan.seed, i) for scene in plan.data_scenes
                for i in range(plan.data_episodes, total)}
    split_folder(raw, data, test_episodes=held_out)
    shutil.rmtree(raw)
    return data


def train_model(out: Path, data: Path, plan: DemoPlan, retrain: bool) -> Path:
    """Fine-tune the tiny VLM on the dataset's train split, or reuse a finished one."""
    from policy.models.tiny import read_marker
    from policy.train.trainer import TrainOptions, train

    model = out / "model"
    marker = read_marker(model) if model.exists() else {}
    if not retrain and marker.get("trained") and marker.get("data") == str(data):
        print(f"      reusing {model} (trained {marker.get('steps')} steps; --retrain to train again)")
        return model
    shutil.rmtree(model, ignore_errors=True)
    summary = train(TrainOptions(data=str(data), model="tiny", out=str(model), epochs=plan.epochs, seed=plan.seed,
                                 downsample_empty=plan.downsample_empty))  # None: train's own defaults
    print(f"      loss {summary['first_loss']:.3f} -> {summary['final_loss']:.3f} in {summary['steps']} steps")
    return model


def bench_model(folder: Path, model: Path, data: Path, plan: DemoPlan) -> dict[str, Any]:
    """Answer the test records (the first ``plan.bench_records``, or all) with the model and score
    them; answers and scores go to ``folder``."""
    from eval.metrics.spatial_score import answer_with_model, format_scores, score_predictions

    answers = answer_with_model(model, data, "test", plan.bench_records, save_to=folder / "predictions.jsonl")
    result = score_predictions(data / "labels.jsonl", answers, split="test", skip_missing=True)
    write_json(folder / "scores.json", result)
    print(format_scores(result))
    return result


def dagger_plan(out: Path, model: Path, data: Path, plan: DemoPlan, workers: int) -> DaggerPlan:
    """The DAgger stage's plan (apps.dagger) from the trained model."""
    from apps.dagger import DaggerPlan, rehearse_scenes

    rehearse = rehearse_scenes(plan.data_scenes, plan.eval_scenes) if plan.dagger_rehearse_episodes else ()
    return DaggerPlan(model=str(model), data=str(data), out=str(out / "dagger"), scenes=plan.eval_scenes,
                      rehearse=rehearse, rehearse_episodes=plan.dagger_rehearse_episodes,
                      iterations=plan.dagger_iterations, episodes=plan.dagger_episodes, epochs=plan.dagger_epochs,
                      eval_episodes=plan.eval_episodes, eval_seed=plan.eval_seed,
                      validation_episodes=plan.validation_episodes, seed=plan.seed, workers=workers,
                      time_limit=plan.time_limit, train_seeds=plan.suite is not None, control=plan.dagger_control,
                      perception=plan.perception, labels_from=plan.labels_from)


def run_aggregation(dagger: DaggerPlan, stages: Stages) -> tuple[str, Path]:
    """DAgger from the trained model; returns the final run's name and model folder (by the DAgger
    plan's rule: the average of the iterations)."""
    from apps.dagger import run_dagger

    result = run_dagger(dagger, stages)
    return result["final"], Path(result["final_model"])


def record_one(out: Path, model: Path, run: str, plan: DemoPlan) -> Path:
    """One episode of the final model (DAgger run ``run``) recorded for Rerun (the first evaluation
    scene, first held-out seed)."""
    import autospatial_sim
    from autospatial_common.files import partial_path
    from autospatial_sim.scene import scene_slug
    from eval.replay.record import record_episode
    from policy import make_policy

    scene = plan.eval_scenes[0]
    # named by the run: a folder resumed with more iterations may hand on another model; a suite's
    # scene ("francis2023/frontal_approach") by its slug, as episode ids name it, not as a subfolder
    path = out / "recordings" / f"vlm-{run}-{scene_slug(scene)}-s{plan.eval_seed}.rrd"
    if path.exists():
        print(f"      reusing {path}")
        return path
    for stale in path.parent.glob("vlm-*.rrd"):   # an earlier final model's
        stale.unlink()
    overrides = {"time_limit": plan.time_limit} if plan.time_limit else {}
    env = autospatial_sim.make_env(scene, perception=plan.perception, **overrides)
    try:
        tmp = partial_path(path)
        record_episode(env, make_policy(f"vlm:{model}"), tmp, plan.eval_seed)
        tmp.replace(path)
    finally:
        env.close()
    return path


def kernel_note(model: Path) -> list[str]:
    """The summary's line on the arithmetic the model was trained with (policy.train.trainer.kernel_path):
    another kernel path gives other weights from the same data, and other closed-loop numbers."""
    from policy.models.tiny import read_marker

    kernels = read_marker(model).get("kernels")
    if not kernels:   # a model trained before the marker recorded it
        return []
    return [f"Trained with {kernels}. The weights, and so these numbers, repeat bit for bit only on "
            "that kernel path; with another instruction set or GPU they differ about as much as "
            "between two seeds (docs/RUNNING.md \"Reproducibility\")."]


def write_summary(out: Path, paths: dict[str, Path], spatial: dict[str, dict[str, Any]], plan: DemoPlan) -> Path:
    """demo.md; ``spatial``: the keyword scores by model (the one as trained, the final one)."""
    from apps.dagger import final_reason
    from apps.dagger import format_value as fmt
    from eval.metrics.aggregate import format_rate

    curve = json.loads((out / "dagger" / "curve.json").read_text(encoding="utf-8"))
    records = next(iter(spatial.values()))["records"]
    perceived = ([f"Every stage ran under the perception `{plan.perception}` (labels from {plan.labels_from}): the "
                  "training images carry the perceived boxes, the model drove and was scored on them "
                  "(docs/PERCEPTION.md).", ""] if plan.perception != "gt" else [])
    lines = ["# AutoSpatial-Sim demo", "", *perceived, f"Spatial benchmark (tiny VLM, {records} test records):", "",
             *[f"- {name}: overall {s['overall']:.3f}, direction {s['direction']:.3f}, zone {s['zone']:.3f}, "
               f"distance {s['distance']:.3f}" for name, s in spatial.items()], "",
             f"Closed loop on held-out seeds ({plan.eval_episodes} per scene of {', '.join(plan.eval_scenes)}, "
             "all scenes pooled):", "",
             "| run | training steps | success (Wilson 95%) | collision (Wilson 95%) | min distance (m) |",
             "|---|---|---|---|---|"]
    names = {"iter0": "VLM as trained", "average": "VLM, average of the DAgger iterations' weights",
             "control": "VLM, same steps as more epochs (control)"}
    for row in curve["rows"]:
        name = names.get(row["run"], f"VLM after DAgger iteration {row['run'][4:]}")
        name += " **(final model)**" if row["run"] == curve["final"] else ""
        lines.append(f"| {name} | {row['steps']} | {format_rate(row['success'], row.get('episodes'))} | "
                     f"{format_rate(row['collision'], row.get('episodes'))} | "
                     f"{fmt(row['min_distance_m'])} |")
    for name, ref in curve["reference"].items():
        lines.append(f"| {name} | - | {format_rate(ref['success'], ref.get('episodes'))} | "
                     f"{format_rate(ref['collision'], ref.get('episodes'))} | "
                     f"{fmt(ref['min_distance_m'])} |")
    reason = final_reason(curve["final"], curve["rule"])
    lines += ["", f"The final model is {reason} (`dagger/curve.md`), never chosen on the held-out seeds.",
              "", f"With {plan.eval_episodes} seeds per scene one episode moves a rate by "
              f"{1 / (plan.eval_episodes * len(plan.eval_scenes)):.2f}; "
              + (f"the final model per scenario with the oracle and straight, on more held-out seeds: "
                 f"`python bench/bench_suite_vlm.py --demo {out}`." if plan.suite else
                 f"the same models on 10 seeds per scene: `python bench/bench_closed_loop.py --demo {out}`."),
              "", *kernel_note(paths["model"]),
              "", "![learning curve](dagger/curve.png)", "", "Files:", "",
              *[f"- {name}: `{path}`" for name, path in paths.items()], ""]
    summary = out / "demo.md"
    summary.write_text("\n".join(lines), encoding="utf-8")
    return summary


def run_demo(out: str | Path = "runs/demo", quick: bool = False, workers: int = 2,
             retrain: bool = False, seed: int | None = None, suite: str | None = None, perception: str = "gt",
             labels_from: str = "gt", overwrite: bool = False) -> dict[str, Path]:
    """Run every stage; returns the paths of what it wrote. ``seed``: the plan's seed (the data,
    the training and the visited episodes; never the held-out seeds) instead of its own;
    ``suite``: train across that suite (suite_plan) instead of the 3-scene demo;
    ``perception``, ``labels_from``: train and evaluate under what the robot perceives (DemoPlan),
    e.g. "noisy:typical" for a model trained on noisy perception (docs/PERCEPTION.md);
    ``overwrite``: delete what ``out`` holds of an earlier demo and start over, instead of
    continuing it."""
    from apps.generate import perception_setting

    out = Path(out)
    plan = suite_plan(suite, quick) if suite else QUICK if quick else FULL
    if seed is not None:
        plan = dataclasses.replace(plan, seed=seed)
    perception_setting(perception, labels_from)   # a bad setting fails before any stage
    plan = dataclasses.replace(plan, perception=perception, labels_from=labels_from)
    if overwrite:   # demo-plan.json: where earlier versions kept the plan
        discard_output(out, "demo", (RUN_FILE, "demo-plan.json"))
    run = start_record(out, plan, quick=quick, workers=workers, retrain=retrain)
    data_dir, model_dir = out / "data", out / "model"
    dagger_stage = dagger_plan(out, model_dir, data_dir, plan, workers)
    stages = Stages(3 + dagger_stage.stage_count() + 2)
    stages.attach(run, out)
    with kept_workers():   # the stages' episodes share two workers, started once
        data = stages.run("generating the spatial VQA dataset", lambda: make_dataset(out, plan, workers))
        model = stages.run("training the tiny VLM", lambda: train_model(out, data, plan, retrain))
        spatial = stages.run("spatial benchmark (keyword score)",
                             lambda: bench_model(out / "spatial", model, data, plan))
        final_run, final = run_aggregation(dagger_stage, stages)
        final_spatial = stages.run("spatial benchmark of the final model",
                                   lambda: bench_model(out / "spatial-final", final, data, plan))
        recording = stages.run("recording one episode of the final model for Rerun",
                               lambda: record_one(out, final, final_run, plan))
    dagger = out / "dagger"
    last_eval = dagger / final_run / "eval"
    paths = {"dataset": data, "model": model, "final model": final, "spatial scores": out / "spatial" / "scores.json",
             "final spatial scores": out / "spatial-final" / "scores.json",
             "evaluation": last_eval / "metrics.json", "report": last_eval / "report.md",
             "learning curve": dagger / "curve.md", "recording": recording}
    summary = write_summary(out, paths, {"as trained": spatial, "final model": final_spatial}, plan)
    run.finish(out)
    print("\nTime per stage (wall clock; CPU: user + system of the demo and its workers):")
    print(stages.table())
    print("\nEverything is in", out)
    for name, path in {**paths, "summary": summary}.items():
        print(f"  {name:<15} {path}")
    print(f"  replay with:    autospatial-sim replay {recording}")
    return {**paths, "summary": summary}
