"""Closed-loop evaluation: run policies over scenes x seeds, headless, in worker processes.

Each episode writes its trajectory and then its row (atomically); a rerun into the same folder
skips the finished episodes and runs the rest. Episodes depend only on (policy, scene, seed),
never on which worker ran them, so the results do not depend on the number of workers.
"""
from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from eval.results import EpisodeJob, EvalFolder, EvaluationError, episode_row, plan_episodes
from eval.trajectory import EpisodeSpec, step_row, write_trajectory

# Policies are built once per worker process (a VLM takes seconds to load) and reset per episode.
_POLICIES: dict[str, Any] = {}


def needs_camera(policy_spec: str) -> bool:
    """Baselines read the ground truth; only the VLM looks at the image."""
    return policy_spec.partition(":")[0].strip().lower() == "vlm"


def _policy(spec: str) -> Any:
    if spec not in _POLICIES:
        from policy import make_policy

        _POLICIES[spec] = make_policy(spec)
    return _POLICIES[spec]


def run_episode(job: EpisodeJob, root: str | Path, record: bool = False) -> dict[str, Any]:
    """Run one episode to its end, write its trajectory (and recording), and return its row."""
    import autospatial_sim

    folder = EvalFolder(root)
    started = time.perf_counter()
    policy = _policy(job.policy)
    overrides = {} if job.time_limit is None else {"time_limit": job.time_limit}
    env = autospatial_sim.make_env(job.scene, camera=record or needs_camera(job.policy), **overrides)
    recorder = None
    try:
        obs, info = env.reset(seed=job.seed)
        policy.reset(seed=job.seed)
        spec = EpisodeSpec.from_info(info)
        if record:
            from eval.recorder import EpisodeRecorder

            recorder = EpisodeRecorder(folder.recording(job.episode_id), job.episode_id, scene=job.scene)
            recorder.log_step(obs, info, None)
        rows = [step_row(info, None)]
        decision_s = 0.0
        max_steps = int(spec.time_limit / spec.dt) + 2     # the env truncates at the time limit
        while True:
            output = policy.act(obs, info)
            decision_s += output.decision_time_s
            obs, _, terminated, truncated, info = env.step(output.command)
            rows.append(step_row(info, output))
            if recorder is not None:
                recorder.log_step(obs, info, output)
            if terminated or truncated:
                break
            if len(rows) > max_steps:
                raise RuntimeError(f"episode {job.episode_id}: the env did not end at its time limit")
    finally:
        if recorder is not None:
            recorder.close()
        env.close()
    events = info["events"]
    end = "collision" if events["collision"] else "goal" if events["goal_reached"] else "timeout"
    recording = f"recordings/{job.episode_id}.rrd" if record else None
    row = episode_row(job, spec, rows, end, recording)
    write_trajectory(folder.trajectory(job.episode_id), rows)
    folder.save_episode(row, job, {"wall_s": time.perf_counter() - started,
                                   "decision_s": decision_s, "steps": len(rows) - 1})
    return row


def _init_worker(threads: int) -> None:
    # Read by torch / BLAS at import: the workers share the machine's cores.
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)


def _run_jobs(jobs: Sequence[EpisodeJob], root: Path, record: bool, workers: int,
              on_done: Callable[[dict[str, Any]], None]) -> None:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            on_done(run_episode(job, root, record))
        return
    threads = max(1, (os.cpu_count() or 1) // workers)
    # spawn: a fresh interpreter per worker, safe with PyBullet and torch threads.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker, initargs=(threads,)) as pool:
        pending: dict[Future, EpisodeJob] = {pool.submit(run_episode, job, root, record): job for job in jobs}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    job = pending.pop(future)
                    try:
                        on_done(future.result())
                    except Exception as err:
                        raise RuntimeError(f"episode {job.episode_id} failed: {err}") from err
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise


def evaluate(policies: Sequence[str], scenes: Sequence[str], episodes: int, seed: int, out: str | Path,
             record: bool = False, workers: int = 1, progress: bool = True,
             time_limit: float | None = None) -> dict[str, Any]:
    """Run (or complete) an evaluation and write `metrics.json`; returns its content."""
    from tqdm import tqdm

    from autospatial_sim import load_scene
    from policy import make_policy

    jobs = plan_episodes(policies, scenes, episodes, seed, time_limit)
    for scene in scenes:
        load_scene(scene)                  # a bad name fails here, with its message, not in a worker
    for spec in policies:
        if not needs_camera(spec):         # cheap for baselines; a VLM is checked when loaded
            try:
                make_policy(spec)
            except ValueError as err:
                raise EvaluationError(f"--policy: {err}") from None
    folder = EvalFolder(out)
    folder.root.mkdir(parents=True, exist_ok=True)
    done: dict[str, dict[str, Any]] = {}
    for job in jobs:
        row = folder.finished(job, record)
        if row is not None:
            done[job.episode_id] = row
    todo = [job for job in jobs if job.episode_id not in done]
    with tqdm(total=len(jobs), initial=len(done), desc="evaluate", unit="episode", disable=not progress) as bar:
        def on_done(row: dict[str, Any]) -> None:
            done[row["episode_id"]] = row
            bar.set_postfix_str(f"{row['episode_id']}: {row['end']}", refresh=False)
            bar.update()

        _run_jobs(todo, folder.root, record, workers, on_done)
    config = {"policies": list(policies), "policy_names": list(dict.fromkeys(j.policy_name for j in jobs)),
              "scenes": list(scenes), "episodes": episodes, "seed": seed, "time_limit": time_limit}
    return folder.write_metrics(config, [done[j.episode_id] for j in jobs],
                                config["policy_names"], list(scenes))
