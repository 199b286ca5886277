"""Issue 11's closed-loop targets, measured on a finished demo (or DAgger) folder, one run.

Evaluates, on held-out seeds (default 1000-1009 of crossing, overtaking and frontal_approach:
30 episodes a row, never used by `generate` or the DAgger visits), the model as trained, the model
after every DAgger iteration, the control arm (the same optimizer steps as more epochs of the
first data), each in its own evaluation beside the oracle and the straight baseline on the same
seeds, and prints the table and each target with the measured value:

- the final model's success >= 0.7;
- its collision rate <= half of straight's;
- the final model better than the control (more successes or fewer collisions);
- the spatial keyword score on the held-out split >= 0.7 (the demo's spatial/scores.json).

    python bench/bench_closed_loop.py [--demo runs/demo] [--episodes 10] [--seed 1000] [--workers 2]

The demo's own report uses 3 seeds per scene (9 episodes, one episode = 0.11); this is the
larger sample for the same models. Episodes are deterministic: a rerun into the same --out
reuses every finished episode.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def models_of(demo: Path) -> list[tuple[str, Path]]:
    """(run name, model folder) of a demo folder (OUT/model, OUT/dagger/iterI/model, control) or of
    a DAgger folder (its iterations and control; the start is named in its plan file)."""
    dagger = demo / "dagger" if (demo / "dagger").is_dir() else demo
    plan = dagger / "dagger-plan.json"
    if not plan.exists():
        raise SystemExit(f"--demo {demo}: no DAgger run in it (no {plan})")
    start = Path(json.loads(plan.read_text(encoding="utf-8"))["model"])
    found = [("as trained", start)]
    iterations = sorted((p for p in dagger.glob("iter*/model") if p.parent.name[4:].isdigit()),
                        key=lambda p: int(p.parent.name[4:]))
    found += [(f"DAgger {p.parent.name[4:]}", p) for p in iterations if p.parent.name != "iter0"]
    if (dagger / "control" / "model").is_dir():
        found.append(("control", dagger / "control" / "model"))
    missing = [str(path) for _, path in found if not (path / "autospatial_model.json").exists()]
    if missing:
        raise SystemExit(f"--demo {demo}: unfinished models: {', '.join(missing)}")
    return found


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--demo", default="runs/demo", help="a finished demo folder, or a DAgger --out folder")
    p.add_argument("--scenes", default="crossing,overtaking,frontal_approach", help="comma list of scenes")
    p.add_argument("--episodes", type=int, default=10, help="held-out seeds per scene (default 10)")
    p.add_argument("--seed", type=int, default=1000, help="first held-out seed (default 1000)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=None, help="evaluation folder (default: DEMO/held-out)")
    args = p.parse_args()
    if args.episodes < 1 or args.workers < 1:
        raise SystemExit("--episodes and --workers must be >= 1")

    from apps.dagger import format_value as fmt
    from apps.dagger import pooled_metrics as pooled
    from eval.runner import evaluate
    from policy.tiny import read_marker

    demo = Path(args.demo)
    models = models_of(demo)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    root = Path(args.out) if args.out else demo / "held-out"
    results = []   # one evaluation per model (their folders share the name "model"), baselines beside each
    for run, path in models:
        print(f"\n{run}: {path}", flush=True)
        results.append(evaluate([f"vlm:{path}", "oracle", "straight"], scenes, args.episodes, args.seed,
                                root / run.replace(" ", "-"), workers=args.workers, batch=5))

    table = {run: pooled(m, m["config"]["policy_names"][0]) for (run, _), m in zip(models, results)}
    steps = {run: int(read_marker(path).get("steps") or 0) for run, path in models}
    oracle, straight = pooled(results[0], "oracle"), pooled(results[0], "straight")
    n = oracle["episodes"]
    print(f"\nheld-out seeds {args.seed}-{args.seed + args.episodes - 1} of {', '.join(scenes)}: {n:.0f} episodes a row\n")
    print("| run | own training steps | success | collision | min distance (m) |\n|---|---|---|---|---|")
    for run, row in table.items():
        print(f"| {run} | {steps[run]} | {fmt(row['success'])} | {fmt(row['collision'])} | "
              f"{fmt(row['min_distance_m'])} |")
    for run, row in (("oracle", oracle), ("straight", straight)):
        print(f"| {run} | - | {fmt(row['success'])} | {fmt(row['collision'])} | {fmt(row['min_distance_m'])} |")

    final_run = [run for run in table if run.startswith("DAgger")][-1:] or ["as trained"]
    final = table[final_run[0]]
    limit = straight["collision"] / 2
    checks = [(f"{final_run[0]}: success >= 0.70", final["success"] >= 0.7, f"{final['success']:.2f}"),
              (f"{final_run[0]}: collision <= straight / 2 = {limit:.2f}", final["collision"] <= limit,
               f"{final['collision']:.2f}")]
    if "control" in table:
        control = table["control"]
        better = final["success"] > control["success"] or final["collision"] < control["collision"]
        checks.append((f"{final_run[0]} better than control", better,
                       f"success {final['success']:.2f} vs {control['success']:.2f}, "
                       f"collision {final['collision']:.2f} vs {control['collision']:.2f}"))
    scores = demo / "spatial" / "scores.json"
    if scores.exists():
        overall = float(json.loads(scores.read_text(encoding="utf-8"))["overall"])
        checks.append(("spatial keyword score >= 0.70", overall >= 0.7, f"{overall:.3f}"))
    print()
    for title, ok, value in checks:
        print(f"{'met   ' if ok else 'MISSED'} {title}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
