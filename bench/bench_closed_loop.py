"""Issue 11's closed-loop targets, measured on a finished demo (or DAgger) folder, one run.

Evaluates, on held-out seeds (default 1000-1009 of crossing, overtaking and frontal_approach:
30 episodes a row, never used by `generate` or the DAgger visits), the model as trained, the model
after every DAgger iteration, the average of the iterations' weights, the control arm (the same
optimizer steps as more epochs of the first data), each in its own evaluation, and the oracle and
the straight baseline once on the same seeds, and prints the table and each target with the
measured value:

- the final model's success >= 0.7 (the run the DAgger plan's rule hands on: the average of the
  iterations' weights by default, or the pick on validation seeds, which never overlap these);
- its collision rate <= half of straight's;
- the final model better than the control (more successes or fewer collisions);
- the spatial keyword score on the held-out split >= 0.7, of the model as trained and of the final
  model (the demo's spatial/ and spatial-final/scores.json).

    python bench/bench_closed_loop.py [--demo runs/demo] [--episodes 10] [--seed 1000] [--workers 2]

The demo's own report uses 3 seeds per scene (9 episodes, one episode = 0.11); this is the
larger sample for the same models. Episodes are deterministic: a rerun into the same --out
reuses every finished episode of the same model files (a model trained or averaged again is run
again).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def models_of(demo: Path) -> tuple[list[tuple[str, Path]], str, dict, dict]:
    """(run name, model folder) of a demo folder or of a DAgger folder, from its plan file: the
    start, every iteration's model, the average (from two iterations) and the control arm
    (apps/dagger.py's layout); the name of the final model's run (curve.json); curve.json; the plan."""
    from apps.dagger import run_model

    dagger = demo / "dagger" if (demo / "dagger").is_dir() else demo
    plan_file, curve_file = dagger / "dagger-plan.json", dagger / "curve.json"
    if not plan_file.exists() or not curve_file.exists():
        raise SystemExit(f"--demo {demo}: no finished DAgger run in it (no {plan_file} or {curve_file})")
    plan = json.loads(plan_file.read_text(encoding="utf-8"))
    names = {"iter0": "as trained", **{f"iter{i}": f"DAgger {i}" for i in range(1, plan["iterations"] + 1)}}
    if plan["iterations"] >= 2 and (dagger / "average").is_dir():   # older runs had no average
        names["average"] = "average"
    names["control"] = "control"
    found = [(name, run_model(dagger, Path(plan["model"]), run)) for run, name in names.items()]
    missing = [str(path) for _, path in found if not (path / "autospatial_model.json").exists()]
    if missing:
        raise SystemExit(f"--demo {demo}: unfinished models: {', '.join(missing)}")
    curve = json.loads(curve_file.read_text(encoding="utf-8"))
    return found, names[curve["final"]], curve, plan


def main() -> int:
    from autospatial_common.args import csv_list, positive_int

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--demo", default="runs/demo", help="a finished demo folder, or a DAgger --out folder")
    p.add_argument("--scenes", type=csv_list, default=["crossing", "overtaking", "frontal_approach"],
                   help="comma list of scenes")
    p.add_argument("--episodes", type=positive_int, default=10, help="held-out seeds per scene (default 10)")
    p.add_argument("--seed", type=int, default=1000, help="first held-out seed (default 1000)")
    p.add_argument("--workers", type=positive_int, default=2)
    p.add_argument("--out", default=None, help="evaluation folder (default: DEMO/held-out)")
    args = p.parse_args()

    from apps.dagger import BASELINES, DaggerPlan, final_reason, seeds_overlap
    from apps.dagger import format_value as fmt
    from apps.dagger import pooled_metrics as pooled
    from eval.runner import evaluate
    from policy.tiny import read_marker

    demo = Path(args.demo)
    models, final_run, curve, plan = models_of(demo)
    first, validated = plan.get("validation_seed", 0), plan.get("validation_episodes", 0)
    if seeds_overlap(first, validated, args.seed, args.episodes):
        raise SystemExit(f"--seed {args.seed} --episodes {args.episodes}: these seeds overlap the validation seeds "
                         f"{first}..{first + validated - 1} the models drove for validation")
    scenes = args.scenes
    root = Path(args.out) if args.out else demo / "held-out"

    def run(specs: list[str], folder: str) -> dict:
        return evaluate(specs, scenes, args.episodes, args.seed, root / folder, workers=args.workers,
                        batch=DaggerPlan.batch)

    # one evaluation per model (their folders share the name "model"), the baselines once
    baselines = run(list(BASELINES), "baselines")
    table = {}
    for name, path in models:
        print(f"\n{name}: {path}", flush=True)
        metrics = run([f"vlm:{path}"], name.replace(" ", "-"))
        table[name] = pooled(metrics, metrics["config"]["policy_names"][0])
    steps = {name: int(read_marker(path).get("steps") or 0) for name, path in models}
    oracle, straight = (pooled(baselines, name) for name in BASELINES)
    print(f"\nheld-out seeds {args.seed}-{args.seed + args.episodes - 1} of {', '.join(scenes)}: "
          f"{oracle['episodes']:.0f} episodes a row\n")
    print("| run | own training steps | success | collision | min distance (m) |\n|---|---|---|---|---|")
    for name, row in table.items():
        print(f"| {name} | {steps[name]} | {fmt(row['success'])} | {fmt(row['collision'])} | "
              f"{fmt(row['min_distance_m'])} |")
    for name, row in zip(BASELINES, (oracle, straight)):
        print(f"| {name} | - | {fmt(row['success'])} | {fmt(row['collision'])} | {fmt(row['min_distance_m'])} |")

    # curve.json files older than the rule chose on validation seeds when there were any
    rule = curve.get("rule", "validation" if validated else "last")
    print(f"\nfinal model: {final_run} ({final_reason(curve['final'], rule)})")
    final, control = table[final_run], table["control"]
    limit = straight["collision"] / 2
    better = final["success"] > control["success"] or final["collision"] < control["collision"]
    checks = [(f"{final_run}: success >= 0.70", final["success"] >= 0.7, f"{final['success']:.2f}"),
              (f"{final_run}: collision <= straight / 2 = {limit:.2f}", final["collision"] <= limit,
               f"{final['collision']:.2f}"),
              (f"{final_run} better than control", better,
               f"success {final['success']:.2f} vs {control['success']:.2f}, "
               f"collision {final['collision']:.2f} vs {control['collision']:.2f}")]
    # the spatial answers of the model as trained, and of the final one: the target is that the
    # driving data keeps them (older demo folders have only the first)
    for folder, model in (("spatial", "as trained"), ("spatial-final", final_run)):
        scores = demo / folder / "scores.json"
        if scores.exists():
            overall = float(json.loads(scores.read_text(encoding="utf-8"))["overall"])
            checks.append((f"{model}: spatial keyword score on the held-out split >= 0.70", overall >= 0.7,
                           f"{overall:.3f}"))
    print()
    for title, ok, value in checks:
        print(f"{'met   ' if ok else 'MISSED'} {title}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
