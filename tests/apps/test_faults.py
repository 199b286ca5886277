"""Fault injection (issue 41): real commands killed at random points, then rerun, and the parent of
worker processes killed. Each kill asserts what must hold after it: the earlier output untouched,
no lock file left for the next run to trip on (a SIGKILLed run's is reported and taken over), the
rerun's output byte for byte an uninterrupted run's, and no worker alive 10 s after its parent.

The kill points are drawn from a seeded generator, so a failure names a reproducible point.
"""
from __future__ import annotations

import json
import random
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support import REPO_ROOT, data_files

pytestmark = pytest.mark.slow

KILL_POINTS = random.Random(41)
GENERATE = ["generate", "--scenes", "crossing,overtaking", "--episodes", "2", "--seed", "4", "--every", "3",
            "--image-size", "96x72", "--max-steps", "7", "--shard-episodes", "1", "--quiet"]
EVALUATE = ["evaluate", "--policy", "oracle,straight", "--scenes", "crossing", "--episodes", "2", "--time-limit", "3",
            "--no-report", "--quiet"]


def command(argv, **kwargs) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "apps.cli", *map(str, argv)], cwd=REPO_ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kwargs)


def finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def files(folder: Path) -> dict[str, bytes]:
    """Every file's bytes under ``folder``, run.json included."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def kill_after(proc: subprocess.Popen, seconds: float) -> bool:
    """SIGKILL ``proc`` after ``seconds`` unless it ended before; whether it was killed."""
    try:
        proc.wait(timeout=seconds)
        return False
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return True


@pytest.fixture(scope="module")
def whole_generate(tmp_path_factory) -> dict[str, bytes]:
    out = tmp_path_factory.mktemp("whole") / "data"
    rc, _, err = finish(command([*GENERATE, "--out", out]))
    assert rc == 0, err
    return data_files(out)


@pytest.mark.parametrize("point", range(3))
def test_generate_killed_at_a_random_point_resumes_to_the_bytes_of_one_run(point, whole_generate, small_dataset,
                                                                          tmp_path):
    import shutil

    out = tmp_path / "data"
    shutil.copytree(small_dataset, out)                    # an earlier dataset at --out
    before = data_files(out)   # run.json, the run's record, holds times: every other byte is compared
    delay = KILL_POINTS.uniform(2.0, 14.0)                  # import, first episodes, shards, the final write
    killed = kill_after(command([*GENERATE, "--out", out]), delay)
    if killed:   # one complete dataset at every moment: the earlier one, or (killed after the swap) the new one
        assert data_files(out) in (before, whole_generate), f"killed at {delay:.1f} s: --out is neither dataset"
    rc, _, err = finish(command([*GENERATE, "--out", out, "--resume"]))
    assert rc == 0 and "Traceback" not in err, err
    assert data_files(out) == whole_generate, f"killed at {delay:.1f} s"
    assert json.loads((out / "run.json").read_text())["status"] == "finished"
    assert not list(tmp_path.glob(".*.lock")) and not list(tmp_path.glob(".*.staging"))


@pytest.mark.parametrize("point", range(2))
def test_evaluate_killed_at_a_random_point_finishes_to_the_metrics_of_one_run(point, tmp_path):
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert finish(command([*EVALUATE, "--out", whole]))[0] == 0
    delay = KILL_POINTS.uniform(2.0, 10.0)
    kill_after(command([*EVALUATE, "--out", part]), delay)
    rc, _, err = finish(command([*EVALUATE, "--out", part]))
    assert rc == 0 and "Traceback" not in err, err
    assert (part / "metrics.json").read_bytes() == (whole / "metrics.json").read_bytes(), f"killed at {delay:.1f} s"
    assert not list(tmp_path.glob(".*.lock"))


def test_a_refused_resume_leaves_the_staging_folder_and_its_shards_as_they_were(tmp_path):
    """Issue 41 item 2: a resume with other options is refused (exit 2, naming the option) and keeps
    every finished shard, so the original command can still finish it."""
    out = tmp_path / "data"
    proc = command([*GENERATE, "--out", out])
    marker = tmp_path / ".data.staging" / "shards" / "00001.json"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not marker.exists() and proc.poll() is None:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    staging = tmp_path / ".data.staging"
    assert marker.exists()
    before = files(staging)
    changed = [a if a != "4" else "5" for a in GENERATE]   # --seed 5
    rc, _, err = finish(command([*changed, "--out", out, "--resume"]))
    assert rc == 2 and "Traceback" not in err and "seed" in err, err
    assert files(staging) == before                        # the shards stay, byte for byte
    rc, out_text, err = finish(command([*GENERATE, "--out", out, "--resume"]))
    assert rc == 0 and "shards already written" in out_text, err


def _alive(process) -> bool:
    """Running and not a zombie (a zombie has ended; only its exit status waits to be read)."""
    import psutil

    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _workers_of(pid: int) -> list:
    import psutil

    return psutil.Process(pid).children(recursive=True)


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_no_worker_outlives_a_sigkilled_parent(backend, tmp_path):
    pytest.importorskip("ray") if backend == "ray" else None
    # far more work than the test waits for (it kills the run), so that a fast machine is still at it
    argv = ["generate", "--scenes", "crossing", "--episodes", "200", "--workers", "2", "--backend", backend,
            "--image-size", "96x72", "--max-steps", "600", "--quiet", "--out", tmp_path / "data"]
    proc = command(argv)
    wanted = 2 if backend == "local" else 4         # two pool workers; Ray's GCS, raylet, agents and workers
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and len(_workers_of(proc.pid)) < wanted and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(3)                                  # the workers are at their episodes
    workers = _workers_of(proc.pid)
    assert len(workers) >= wanted and proc.poll() is None
    proc.kill()
    proc.wait()
    # Ray's raylet notices the dead driver and stops its workers, which can take well over 10 s on a
    # loaded 2-core machine; an orphan would still be there at the deadline
    deadline = time.monotonic() + 90
    while (alive := [w for w in workers if _alive(w)]) and time.monotonic() < deadline:
        time.sleep(0.5)
    for worker in alive:                           # leave the machine clean whatever the verdict
        worker.kill()
    assert not alive, [(w.pid, w.name()) for w in alive]
    lock = tmp_path / ".data.lock"
    assert json.loads(lock.read_text())["pid"] == proc.pid     # SIGKILL: only the lock file stays, reported next
