"""The hostile corpus (issue 41): a table of bad inputs over the command line, the files every
reader takes (scenes, datasets and their manifests, models, metrics, ``.rrd`` recordings, labeler
settings, predictions), paths that are not what they seem (FIFOs, devices, folders, symlinks, paths
out of a folder), and locks. Each case asserts the exact outcome: the exit status, one line
``autospatial-sim COMMAND: error: ...`` naming the input and the field, no traceback, and not one
byte changed in the files that were there before (inputs and earlier outputs alike).

A case is ``(id, argv, status, expected words)``. ``argv`` may name what :func:`materials` builds:
``{data}`` a copy of the session's small dataset (damaged by the case's ``damage``, see DAMAGES),
``{metrics}`` a copy of a small evaluation's metrics.json, ``{model}`` a copy of the tiny model,
``{rrd}`` a recording, ``{fifo}`` a FIFO, ``{tmp}`` the case's own folder, ``{bad}`` the static
corpus in tests/data/bad_inputs. The HTTP server's cases are in tests/policy/test_serve_hostile.py,
the kills at random points in tests/apps/test_faults.py.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from apps.cli import main
from tests.support import REPO_ROOT

BAD = REPO_ROOT / "tests" / "data" / "bad_inputs"
HANG_S = 60          # a case still running after this is a hang (a FIFO read, a device): it fails


def snapshot(root: Path) -> dict[str, bytes | str]:
    """Every regular file's bytes and every link's target under ``root`` (nothing else is read)."""
    out: dict[str, bytes | str] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_symlink():
            out[rel] = f"-> {os.readlink(path)}"
        elif path.is_file():
            out[rel] = path.read_bytes()
    return out


class _Hang(Exception):
    pass


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """Exit status and stderr of one in-process command; a hang past HANG_S fails the case."""
    def alarm(signum, frame):
        raise _Hang(f"{' '.join(map(str, argv))} still runs after {HANG_S} s")

    previous = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(HANG_S)
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as stop:        # argparse's own errors
        rc = stop.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    return rc, capsys.readouterr().err


def assert_one_line(err: str, command: str, words: tuple[str, ...]) -> None:
    """The contract's refusal: no traceback; one error line, the last, naming what ``words`` say."""
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith(f"autospatial-sim {command}: error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], err
    for word in words:
        assert word in errors[0], (word, errors[0])


# ---------------------------------------------------------------------------------------- materials
def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _link(path: Path, target: str | Path) -> Path:
    path.symlink_to(target)
    return path


@pytest.fixture(scope="module")
def session_metrics(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("metrics") / "eval"
    assert main(["evaluate", "--policy", "straight", "--scenes", "crossing,frontal_approach", "--episodes", "2",
                 "--time-limit", "2", "--no-report", "--quiet", "--out", str(out)]) == 0
    return out / "metrics.json"


@pytest.fixture(scope="module")
def session_rrd(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rrd") / "eval"
    assert main(["evaluate", "--policy", "straight", "--scenes", "crossing", "--episodes", "1", "--time-limit", "1",
                 "--record", "--no-report", "--quiet", "--out", str(out)]) == 0
    return next((out / "recordings").glob("*.rrd"))


# ------------------------------------------------------------------ dataset damages (DATA READERS x DAMAGES)
def _json(path: Path):
    return json.loads(path.read_text())


def _rewrite_manifest(folder: Path, change: Callable[[dict], object]) -> None:
    manifest = _json(folder / "manifest.json")
    change(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))


def _reseal(folder: Path, llava_change: Callable[[list], None] | None = None,
            labels_change: Callable[[list], None] | None = None) -> None:
    """Edit llava.json / labels.jsonl and write a manifest that matches them again: what a careful
    forger does, so only the content checks can catch it."""
    from labeler.dataset import seal_folder

    llava = _json(folder / "llava.json")
    labels = [json.loads(line) for line in (folder / "labels.jsonl").read_text().splitlines() if line.strip()]
    if llava_change:
        llava_change(llava)
    if labels_change:
        labels_change(labels)
    (folder / "llava.json").write_text(json.dumps(llava))
    (folder / "labels.jsonl").write_text("".join(json.dumps(x) + "\n" for x in labels))
    kept = {k: v for k, v in _json(folder / "manifest.json").items() if k not in ("files", "counts", "shards")}
    (folder / "manifest.json").unlink()
    seal_folder(folder, kept)


def _first_image(folder: Path) -> Path:
    return sorted((folder / "images").iterdir())[0]


def _set_image(value: str) -> Callable[[list], None]:
    def change(rows: list) -> None:
        rows[0]["image"] = value
    return change


def _symlink_image_out(folder: Path) -> None:
    image = _first_image(folder)
    outside = folder.parent / "outside.jpg"
    shutil.copyfile(image, outside)
    image.unlink()
    image.symlink_to(outside)
    _reseal(folder)


DAMAGES: dict[str, tuple[Callable[[Path], object], str]] = {
    "manifest_missing": (lambda d: (d / "manifest.json").unlink(), "incomplete dataset folder (manifest.json missing"),
    "manifest_lost_file_list": (lambda d: _rewrite_manifest(d, lambda m: m.pop("files")),
                                "manifest.json: field 'files' is missing"),
    "manifest_empty_file_list": (lambda d: _rewrite_manifest(d, lambda m: m.update(files={})),
                                 "manifest.json: field 'files' is empty"),
    "list_lost_and_llava_emptied": (lambda d: (_rewrite_manifest(d, lambda m: m.pop("files")),
                                               (d / "llava.json").write_text("[]")), "field 'files' is missing"),
    "manifest_not_object": (lambda d: (d / "manifest.json").write_text("[1, 2]"), "not a dataset manifest"),
    "manifest_truncated": (lambda d: (d / "manifest.json").write_text('{"format": "autospatial-vqa/1", "fi'),
                           "malformed dataset manifest"),
    "manifest_nan_count": (lambda d: (d / "manifest.json").write_text(
        (d / "manifest.json").read_text().replace('"records": 6', '"records": NaN', 1)),
        "field 'records' is NaN, which is not a JSON number"),
    "manifest_other_format": (lambda d: _rewrite_manifest(d, lambda m: m.update(format="autospatial-vqa/0")),
                              "field 'format' is 'autospatial-vqa/0'"),
    "manifest_count_mismatch": (lambda d: _rewrite_manifest(d, lambda m: m["counts"].update(records=7)),
                                "holds 6 records, but manifest.json field 'counts.records' says 7"),
    "manifest_count_string": (lambda d: _rewrite_manifest(d, lambda m: m["counts"].update(records="6")),
                              "field 'counts.records' must be a count of records"),
    "manifest_lists_path_out": (lambda d: _rewrite_manifest(d, lambda m: m["files"].update(
        {"../elsewhere.jpg": {"bytes": 1, "sha256": "0" * 64}})), "path '../elsewhere.jpg' leads out of"),
    "manifest_lists_absolute_path": (lambda d: _rewrite_manifest(d, lambda m: m["files"].update(
        {"/etc/hostname": {"bytes": 1, "sha256": "0" * 64}})), "path '/etc/hostname' is absolute"),
    "manifest_facts_without_hash": (lambda d: _rewrite_manifest(d, lambda m: m["files"]["llava.json"].pop("sha256")),
                                    "field 'files.llava.json' needs 'bytes' (an integer) and 'sha256'"),
    "manifest_without_llava": (lambda d: _rewrite_manifest(d, lambda m: m["files"].pop("llava.json")),
                               "field 'files' does not list llava.json"),
    "llava_emptied": (lambda d: (d / "llava.json").write_text("[]\n"), "llava.json: does not match manifest.json"),
    "labels_line_added": (lambda d: open(d / "labels.jsonl", "a").write("\n"),
                          "labels.jsonl: does not match manifest.json"),
    "image_missing": (lambda d: _first_image(d).unlink(), "missing, but listed in manifest.json"),
    "image_changed": (lambda d: _first_image(d).write_bytes(b"\xff\xd8 not the image"),
                      ".jpg: does not match manifest.json"),
    "image_extra": (lambda d: (d / "images" / "zz-extra.jpg").write_bytes(b"x"),
                    "images/zz-extra.jpg: not listed in manifest.json"),
    "file_extra": (lambda d: (d / "notes.txt").write_text("mine"), "notes.txt: not listed in manifest.json"),
    "llava_is_fifo": (lambda d: ((d / "llava.json").unlink(), _fifo(d / "llava.json")),
                      "llava.json: dataset file is a FIFO (named pipe), not a regular file"),
    "manifest_is_fifo": (lambda d: ((d / "manifest.json").unlink(), _fifo(d / "manifest.json")),
                         "manifest.json: dataset manifest is a FIFO (named pipe), not a regular file"),
    "labels_is_folder": (lambda d: ((d / "labels.jsonl").unlink(), (d / "labels.jsonl").mkdir()),
                         "labels.jsonl: dataset file is a folder, not a regular file"),
    "image_path_up": (lambda d: _reseal(d, _set_image("../outside.jpg"), _set_image("../outside.jpg")),
                      "field 'image': path '../outside.jpg' leads out of"),
    "image_path_absolute": (lambda d: _reseal(d, _set_image("/etc/hostname"), _set_image("/etc/hostname")),
                            "field 'image': path '/etc/hostname' is absolute"),
    "image_symlink_out": (_symlink_image_out, "leads out of"),
    "image_path_unlisted": (lambda d: _reseal(d, _set_image("images/none.jpg"), _set_image("images/none.jpg")),
                            "'images/none.jpg' is not a file that manifest.json lists"),
    "images_disagree": (lambda d: _reseal(d, None, _set_image("images/other.jpg")),
                        "but labels.jsonl gives 'images/other.jpg'"),
    "llava_not_a_list": (lambda d: _reseal(d, lambda rows: (rows.clear(), rows.append("x"))),
                         "record 0: a llava record is an object with a string 'id'"),
    "record_without_id": (lambda d: _reseal(d, lambda rows: rows[0].pop("id")),
                          "a llava record is an object with a string 'id'"),
    "dataset_is_a_file": (lambda d: (shutil.rmtree(d), d.write_text("x")), "not a dataset folder"),
}

# the commands that read a dataset folder: (argv, the command named in the error line)
DATA_READERS = {
    "stats": (["dataset", "stats", "{data}", "--out", "{tmp}/stats"], "dataset"),
    "split": (["dataset", "split", "{data}", "--out", "{tmp}/split"], "dataset"),
    "train": (["train", "--data", "{data}", "--out", "{tmp}/model", "--quiet"], "train"),
}
# damages a reader of labels.jsonl alone (bench-spatial --labels) finds too: the folder-level ones
FOLDER_DAMAGES = [name for name in DAMAGES if not name.startswith(("image_path", "images_", "llava_not", "record_"))
                  and name not in ("image_symlink_out", "dataset_is_a_file")]


def _materials(tmp: Path, small_dataset: Path) -> dict[str, str]:
    data = tmp / "data"
    shutil.copytree(small_dataset, data, symlinks=True)
    return {"data": str(data), "tmp": str(tmp), "bad": str(BAD)}


@pytest.mark.parametrize("reader", sorted(DATA_READERS))
@pytest.mark.parametrize("damage", sorted(DAMAGES))
def test_damaged_dataset_folders_are_refused_by_every_reader(damage, reader, small_dataset, tmp_path, capsys):
    values = _materials(tmp_path, small_dataset)
    change, words = DAMAGES[damage]
    change(Path(values["data"]))
    argv, command = DATA_READERS[reader]
    before = snapshot(tmp_path)
    rc, err = run_cli([a.format(**values) for a in argv], capsys)
    assert rc == 2, err
    assert_one_line(err, command, (words,))
    assert snapshot(tmp_path) == before          # nothing written, nothing changed


@pytest.mark.parametrize("damage", FOLDER_DAMAGES)
def test_bench_spatial_refuses_the_labels_of_a_damaged_folder(damage, small_dataset, tmp_path, capsys):
    values = _materials(tmp_path, small_dataset)
    change, words = DAMAGES[damage]
    change(Path(values["data"]))
    predictions = tmp_path / "p.jsonl"
    predictions.write_text('{"id": "x", "answer": "red: left"}\n')
    before = snapshot(tmp_path)
    rc, err = run_cli(["bench-spatial", "--labels", Path(values["data"]) / "labels.jsonl", "--predictions",
                       predictions], capsys)
    assert rc == 2, err
    assert_one_line(err, "bench-spatial", (words,) if "fifo" not in damage else ("FIFO",))
    assert snapshot(tmp_path) == before


def test_a_sound_copy_passes_every_reader(small_dataset, tmp_path, capsys):
    """The control of the table above: the same commands on the undamaged copy succeed."""
    values = _materials(tmp_path, small_dataset)
    for reader in ("stats", "split"):
        argv, _ = DATA_READERS[reader]
        rc, err = run_cli([a.format(**values) for a in argv], capsys)
        assert rc == 0, err


# ------------------------------------------------------------------------------------------- scene files
SCENE_CASES = {
    "overflow_float": "field 'robot.jitter' must be a finite number (got inf)",
    "count_string": "field 'pedestrians.flow[0].count' must be int, got str '3'",
    "goal_short": "field 'robot.goal' must be [x, y] with two finite numbers",
    "nested_unknown": "unknown field 'robot.extra'",
    "speed_reversed": "field 'pedestrians.flow[0].speed' low must be <= high",
    "count_huge": "field 'pedestrians.flow[0].count' must be in [1, 200]",
    "region_nan": "field 'pedestrians.flow[0].start' must be [[x_low, x_high], [y_low, y_high]]",
    "unknown_body": "field 'pedestrians.body' must be one of 'humanoid', 'person', 'capsule'",
    "time_limit_negative": "field 'time_limit' must be > 0",
    "flow_not_table": "field 'pedestrians.flow' must be list, got int 5",
    "empty": "empty.toml: missing field 'name'",
    "nul_bytes": "nul_bytes.toml: not valid TOML",
}


def _scene_in(tmp: Path, kind: str) -> Path:
    """A scene path that is not a scene file: a FIFO, a folder, a device, a link loop, a dangling link."""
    path = tmp / f"{kind}.toml"
    {"fifo": lambda: _fifo(path), "folder": lambda: path.mkdir(), "device": lambda: _link(path, "/dev/zero"),
     "loop": lambda: (_link(path, tmp / "loop2.toml"), _link(tmp / "loop2.toml", path)),
     "dangling": lambda: _link(path, tmp / "nowhere.toml")}[kind]()
    return path


SCENE_PATHS = {"fifo": "is a FIFO (named pipe), not a regular file", "folder": "is a folder, not a regular file",
               "device": "is a character device, not a regular file", "loop": "Too many levels of symbolic links",
               "dangling": "cannot read scene file (No such file or directory)"}


@pytest.mark.parametrize("case", sorted(SCENE_CASES) + [f"path:{kind}" for kind in sorted(SCENE_PATHS)])
def test_bad_scene_files_are_refused_before_any_episode(case, tmp_path, capsys):
    if case.startswith("path:"):
        scene, words = _scene_in(tmp_path, case[5:]), SCENE_PATHS[case[5:]]
    else:
        scene, words = BAD / "scenes" / f"{case}.toml", SCENE_CASES[case]
    before = snapshot(tmp_path)
    rc, err = run_cli(["evaluate", "--policy", "straight", "--scenes", scene, "--episodes", "1",
                       "--out", tmp_path / "eval", "--quiet"], capsys)
    assert rc == 2, err
    assert_one_line(err, "evaluate", (scene.name, words))
    assert snapshot(tmp_path) == before and not (tmp_path / "eval").exists()


# --------------------------------------------------------------------------------------- metrics files
def _metrics_edit(change: Callable[[dict], object]) -> Callable[[Path], None]:
    def edit(path: Path) -> None:
        data = _json(path)
        change(data)
        path.write_text(json.dumps(data))
    return edit


def _text_edit(old: str, new: str) -> Callable[[Path], None]:
    def edit(path: Path) -> None:
        text = path.read_text()
        assert old in text
        path.write_text(text.replace(old, new, 1))
    return edit


def _row(k: int, **metrics) -> Callable[[dict], None]:
    return lambda data: data["episodes"][k]["metrics"].update(metrics)


METRICS_DAMAGES: dict[str, tuple[Callable[[Path], object], str]] = {
    "success_nan": (_text_edit('"success": false', '"success": NaN'), "field 'success' is NaN, which is not a JSON"),
    "metric_infinity": (_text_edit('"spl": 0.0', '"spl": -Infinity'), "field 'spl' is -Infinity"),
    "metric_overflow": (_text_edit('"spl": 0.0', '"spl": 1e999'), "field 'metrics.spl' is inf, not a finite number"),
    "rate_above_one": (_metrics_edit(_row(0, collision=1.5)), "field 'metrics.collision' is 1.5; a rate is in [0, 1]"),
    "rate_negative": (_metrics_edit(_row(1, success=-0.5)), "episodes[1] (straight, crossing, seed 1): field "
                                                            "'metrics.success' is -0.5; a rate is in [0, 1]"),
    "fraction_above_one": (_metrics_edit(_row(0, intimate_fraction=2.0)), "'metrics.intimate_fraction' is 2.0"),
    "metric_string": (_metrics_edit(_row(0, min_distance_m="far")), "'metrics.min_distance_m' is 'far', not a finite"),
    "duplicate_row": (_metrics_edit(lambda d: d["episodes"].append(dict(d["episodes"][0]))),
                      "episodes[4] (straight, crossing, seed 0): the same policy, scene and seed as episodes[0]"),
    "seed_string": (_metrics_edit(lambda d: d["episodes"][2].update(seed="2")),
                    "episodes[2]: field 'seed' must be an integer, got '2'"),
    "seed_bool": (_metrics_edit(lambda d: d["episodes"][2].update(seed=True)), "field 'seed' must be an integer"),
    "policy_missing": (_metrics_edit(lambda d: d["episodes"][0].pop("policy")),
                       "episodes[0]: field 'policy' must be a string, got None"),
    "metrics_not_object": (_metrics_edit(lambda d: d["episodes"][0].update(metrics=[1])),
                           "field 'metrics' must be an object"),
    "row_not_object": (_metrics_edit(lambda d: d["episodes"].__setitem__(0, 7)), "episodes[0]: an episode row is an"),
    "episodes_not_list": (_metrics_edit(lambda d: d.update(episodes={"a": 1})), "field 'episodes' must be a list"),
    "format_other": (_metrics_edit(lambda d: d.update(format="metrics/v0")), "field 'format' is 'metrics/v0'"),
    "top_level_list": (lambda p: p.write_text("[]"), "field 'format' is 'list'"),
    "not_json": (lambda p: p.write_text('{"format": '), "malformed metrics file"),
    "not_utf8": (lambda p: p.write_bytes(b'{"format": "\xff"}'), "metrics file is not UTF-8 text"),
    "fifo": (lambda p: (p.unlink(), _fifo(p)), "metrics file is a FIFO (named pipe), not a regular file"),
    "folder_without_metrics": (lambda p: (p.unlink(), p.mkdir()),
                               "metrics.json/metrics.json: cannot read metrics file (No such file or directory)"),
}


@pytest.mark.parametrize("side", ["baseline", "candidate"])
@pytest.mark.parametrize("damage", sorted(METRICS_DAMAGES))
def test_compare_refuses_damaged_metrics_naming_the_file_and_row(damage, side, session_metrics, tmp_path, capsys):
    good, bad = tmp_path / "good" / "metrics.json", tmp_path / "bad" / "metrics.json"
    for path in (good, bad):
        path.parent.mkdir()
        shutil.copyfile(session_metrics, path)
    change, words = METRICS_DAMAGES[damage]
    change(bad)
    before = snapshot(tmp_path)
    pair = [good, bad] if side == "candidate" else [bad, good]
    rc, err = run_cli(["compare", *pair, "--out", tmp_path / "cmp"], capsys)
    assert rc == 2, err
    assert_one_line(err, "compare", (str(bad), words))
    assert snapshot(tmp_path) == before and not (tmp_path / "cmp").exists()


def test_compare_of_two_sound_copies_has_no_regression(session_metrics, tmp_path, capsys):
    rc, err = run_cli(["compare", session_metrics, session_metrics, "--out", tmp_path / "cmp"], capsys)
    assert rc == 0, err


# ----------------------------------------------------------------------------------- .rrd recordings
RRD_DAMAGES: dict[str, tuple[Callable[[Path, Path], object], str]] = {
    "missing": (lambda src, p: None, "no such file"),
    "empty": (lambda src, p: p.write_bytes(b""), "not a Rerun recording"),
    "not_rrd": (lambda src, p: p.write_text("hello, not a recording"), "not a Rerun recording"),
    "truncated": (lambda src, p: p.write_bytes(src.read_bytes()[:40]), "holds no recording"),
    "fifo": (lambda src, p: _fifo(p), "is a FIFO (named pipe), not a regular file"),
    "folder": (lambda src, p: p.mkdir(), "is a folder, not a regular file"),
    "device": (lambda src, p: _link(p, "/dev/zero"), "is a character device, not a regular file"),
}


@pytest.mark.parametrize("damage", sorted(RRD_DAMAGES))
def test_replay_refuses_what_is_not_a_recording(damage, session_rrd, tmp_path, capsys):
    path = tmp_path / "episode.rrd"
    change, words = RRD_DAMAGES[damage]
    change(session_rrd, path)
    before = snapshot(tmp_path)
    rc, err = run_cli(["replay", path, "--no-viewer"], capsys)
    assert rc == 2, err
    assert_one_line(err, "replay", (str(path), words))
    assert snapshot(tmp_path) == before


# ----------------------------------------------------------------------------------------- model folders
def _model_damage(name: str) -> Callable[[Path], object]:
    return {
        "missing": lambda m: shutil.rmtree(m),
        "is_a_file": lambda m: (shutil.rmtree(m), m.write_text("x")),
        "no_config": lambda m: (m / "config.json").unlink(),
        "config_malformed": lambda m: (m / "config.json").write_text("{"),
        "config_nan": lambda m: _text_edit('"image_token_index": 3', '"image_token_index": NaN')(m / "config.json"),
        "config_not_object": lambda m: (m / "config.json").write_text("[]"),
        "config_fifo": lambda m: ((m / "config.json").unlink(), _fifo(m / "config.json")),
        "weights_fifo": lambda m: ((m / "model.safetensors").unlink(), _fifo(m / "model.safetensors")),
        "weights_truncated": lambda m: (m / "model.safetensors").write_bytes(
            (m / "model.safetensors").read_bytes()[:100]),
        "weights_missing": lambda m: (m / "model.safetensors").unlink(),
        "marker_malformed": lambda m: (m / "autospatial_model.json").write_text("{"),
        "tokenizer_malformed": lambda m: (m / "tokenizer.json").write_text("{"),
    }[name]


MODEL_DAMAGES = {
    "missing": "not a model folder (no such folder)", "is_a_file": "not a model folder (not a folder)",
    "no_config": "not a model folder (no config.json)", "config_malformed": "config.json:1: malformed model config",
    "config_nan": "field 'image_token_index' is NaN", "config_not_object": "a model config is a JSON object",
    "config_fifo": "config.json: model file is a FIFO", "weights_fifo": "model.safetensors: model file is a FIFO",
    "weights_truncated": "cannot load the model", "weights_missing": "cannot load the model",
    "marker_malformed": "autospatial_model.json:1: malformed model marker",
    "tokenizer_malformed": "cannot load the model",
}


@pytest.mark.parametrize("damage", sorted(MODEL_DAMAGES))
def test_serve_refuses_a_damaged_model_folder_naming_it(damage, tiny_model, tmp_path, capsys):
    model = tmp_path / "model"
    shutil.copytree(tiny_model, model)
    _model_damage(damage)(model)
    before = snapshot(tmp_path)
    rc, err = run_cli(["serve", model, "--port", "0"], capsys)
    assert rc == 2, err
    assert_one_line(err, "serve", (str(model), MODEL_DAMAGES[damage]))
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------------ paths that are not what they seem
def _input_paths(tmp: Path) -> dict[str, Path]:
    return {"fifo": _fifo(tmp / "input.fifo"), "folder": (tmp / "input.d"), "device": _link(tmp / "dev", "/dev/zero")}


INPUT_OPTIONS = {   # an option that reads a file: argv with {path}, the command, what the file is called
    "generate --config": (["generate", "--scenes", "crossing", "--episodes", "1", "--config", "{path}",
                           "--out", "{tmp}/out"], "generate", "labeler config"),
    "label-tracks FILE": (["label-tracks", "{path}", "--out", "{tmp}/out"], "label-tracks", "file"),
    "bench-spatial --predictions": (["bench-spatial", "--labels", "{tmp}/labels_only.jsonl", "--predictions",
                                     "{path}"], "bench-spatial", "file"),
    "evaluate --gates": (["evaluate", "--policy", "straight", "--scenes", "crossing", "--episodes", "1",
                          "--gates", "{path}", "--out", "{tmp}/out"], "evaluate", "gate file"),
}
KINDS = {"fifo": "is a FIFO (named pipe), not a regular file", "folder": "is a folder, not a regular file",
         "device": "is a character device, not a regular file"}


@pytest.mark.parametrize("kind", sorted(KINDS))
@pytest.mark.parametrize("option", sorted(INPUT_OPTIONS))
def test_fifos_devices_and_folders_are_refused_where_a_file_is_read(option, kind, tmp_path, capsys):
    paths = _input_paths(tmp_path)
    paths["folder"].mkdir()
    labels = tmp_path / "labels_only.jsonl"
    labels.write_text('{"id": "a", "pedestrians": []}\n')
    argv, command, what = INPUT_OPTIONS[option]
    values = {"path": str(paths[kind]), "tmp": str(tmp_path), "bad": str(tmp_path / "x")}
    before = snapshot(tmp_path)
    rc, err = run_cli([a.format(**values) for a in argv], capsys)      # a FIFO read would hang: HANG_S fails it
    assert rc == 2, err
    assert_one_line(err, command, (str(paths[kind]), f"{what} {KINDS[kind]}"))
    assert snapshot(tmp_path) == before and not (tmp_path / "out").exists()


OVERWRITE_GEN = ["generate", "--scenes", "crossing", "--episodes", "1", "--max-steps", "3", "--overwrite", "--out",
                 "{target}"]
OUTPUT_OPTIONS = {   # an option that writes a file or folder, given something that must not be written over
    "generate --out file": (["generate", "--scenes", "crossing", "--episodes", "1", "--out", "{target}"], "generate",
                            "file", "exists and is not a folder"),
    "dataset split --out file": (["dataset", "split", "{data}", "--out", "{target}"], "dataset", "file",
                                 "exists and is not a folder"),
    "bench-spatial --out folder": (["bench-spatial", "--labels", "{data}/labels.jsonl", "--predictions",
                                    "{tmp}/p.jsonl", "--out", "{target}"], "bench-spatial", "folder",
                                   "exists and is a folder; give a file path to write"),
    "bench-spatial --out fifo": (["bench-spatial", "--labels", "{data}/labels.jsonl", "--predictions",
                                  "{tmp}/p.jsonl", "--out", "{target}"], "bench-spatial", "fifo",
                                 "exists and is a FIFO (named pipe); give a file path to write"),
    "bench-spatial --out device": (["bench-spatial", "--labels", "{data}/labels.jsonl", "--predictions",
                                    "{tmp}/p.jsonl", "--out", "{target}"], "bench-spatial", "device",
                                   "exists and is a character device; give a file path to write"),
    "evaluate --out file": (["evaluate", "--policy", "straight", "--scenes", "crossing", "--episodes", "1",
                             "--out", "{target}", "--quiet"], "evaluate", "file", "exists and is not a folder"),
    "compare --out file": (["compare", "{metrics}", "{metrics}", "--out", "{target}"], "compare", "file",
                           "exists and is not a folder"),
    # --overwrite deletes only a folder of its own command (issue 41, item 2): others stay as they are
    "generate --overwrite files": (OVERWRITE_GEN, "generate", "files",
                                   "holds files that are not the output of a `generate` run (notes.txt)"),
    "generate --overwrite dataset of another": (OVERWRITE_GEN,
                                                "generate", "split",
                                                "holds a run of `dataset split`, not of `generate`"),
    "train --overwrite files": (["train", "--data", "{data}", "--overwrite", "--out", "{target}", "--quiet"], "train",
                                "files", "holds files that are not the output of a `train` run (notes.txt)"),
    "train --overwrite file": (["train", "--data", "{data}", "--overwrite", "--out", "{target}", "--quiet"], "train",
                               "file", "exists and is not a folder"),
    "demo --overwrite files": (["demo", "--overwrite", "--out", "{target}"], "demo", "files",
                               "holds files that are not the output of a `demo` run (notes.txt)"),
}


@pytest.mark.parametrize("option", sorted(OUTPUT_OPTIONS))
def test_outputs_never_write_over_what_is_not_theirs(option, small_dataset, session_metrics, tmp_path, capsys):
    values = _materials(tmp_path, small_dataset)
    (tmp_path / "p.jsonl").write_text('{"id": "x", "answer": "red: left"}\n')
    argv, command, kind, words = OUTPUT_OPTIONS[option]
    target = tmp_path / "target"
    {"file": lambda: target.write_text("mine"), "folder": lambda: target.mkdir(), "fifo": lambda: _fifo(target),
     "device": lambda: _link(target, "/dev/null"), "files": lambda: _folder_of(target, {"notes.txt": "mine"}),
     "split": lambda: run_cli(["dataset", "split", values["data"], "--out", target], capsys)}[kind]()
    values.update(target=str(target), metrics=str(session_metrics))
    before = snapshot(tmp_path)
    rc, err = run_cli([a.format(**values) for a in argv], capsys)
    assert rc == 2, err
    assert_one_line(err, command, (str(target), words))
    assert snapshot(tmp_path) == before


def _folder_of(folder: Path, files: dict[str, str]) -> Path:
    folder.mkdir()
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


@pytest.mark.slow
def test_a_symlinked_out_is_written_where_it_points_and_the_link_kept(small_dataset, session_metrics, tmp_path,
                                                                      capsys):
    values = _materials(tmp_path, small_dataset)
    for name, argv in [("split", ["dataset", "split", values["data"], "--out"]),
                       ("generate", ["generate", "--scenes", "crossing", "--episodes", "1", "--max-steps", "3",
                                     "--image-size", "96x72", "--quiet", "--out"]),
                       ("compare", ["compare", session_metrics, session_metrics, "--out"]),
                       ("evaluate", ["evaluate", "--policy", "straight", "--scenes", "crossing", "--episodes", "1",
                                     "--time-limit", "1", "--no-report", "--quiet", "--out"])]:
        real = tmp_path / f"real-{name}"
        link = _link(tmp_path / f"link-{name}", real)
        for attempt in range(2):                   # a new folder behind the link, then one replaced
            rc, err = run_cli([*argv, link], capsys)
            assert rc == 0, (name, attempt, err)
            assert link.is_symlink() and Path(os.readlink(link)) == real and real.is_dir(), name
            assert any(real.iterdir()), name
        assert not list(tmp_path.glob(".link-*")) and not list(tmp_path.glob(".*.lock")), name


# ------------------------------------------------------------------------------------------------ locks
def _lock_file(folder: Path) -> Path:
    return folder.with_name(f".{folder.name}.lock")


@pytest.mark.slow
def test_a_lock_left_by_a_killed_run_is_reported_and_taken_over(small_dataset, tmp_path, capsys):
    values = _materials(tmp_path, small_dataset)
    out = tmp_path / "split"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from autospatial_common.files import "
                               "FolderLock; lock = FolderLock(sys.argv[1]); print('held', flush=True); time.sleep(600)",
                               str(out)], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc, err = run_cli(["dataset", "split", values["data"], "--out", out], capsys)      # a live holder
        assert rc == 2 and f"is being written by another run (pid {holder.pid}, since" in err, err
        assert_one_line(err, "dataset", (str(out),))
        holder.kill()                                     # SIGKILL: the lock file stays, its flock goes
        holder.wait()
        assert f'"pid": {holder.pid}' in _lock_file(out).read_text()
        rc, err = run_cli(["dataset", "split", values["data"], "--out", out], capsys)
        assert rc == 0, err
        assert f"taking over the lock left by a run that ended without releasing it (pid {holder.pid}" in err
        assert not _lock_file(out).exists()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()


def test_a_lock_whose_holder_lives_is_refused_even_without_its_flock(small_dataset, tmp_path, capsys):
    """A file system where flock is not shared between hosts or processes: the record decides."""
    import socket

    from autospatial_common.files import process_start

    values = _materials(tmp_path, small_dataset)
    out = tmp_path / "split"
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        _lock_file(out).write_text(json.dumps({"pid": sleeper.pid, "start": process_start(sleeper.pid),
                                               "host": socket.gethostname(), "since": 0, "command": "split"}))
        rc, err = run_cli(["dataset", "split", values["data"], "--out", out], capsys)
        assert rc == 2 and f"pid {sleeper.pid}, since" in err, err
        assert _lock_file(out).exists() and not out.exists()
    finally:
        sleeper.kill()
        sleeper.wait()


@pytest.mark.slow
@pytest.mark.parametrize("ending", ["success", "failure", "ctrl-c", "sigterm"])
def test_no_lock_file_stays_beside_an_output_however_the_run_ends(ending, tmp_path):
    out = tmp_path / "data"
    # a run that is signalled has far more work left after its first shard than a fast machine does
    # before the signal lands
    episodes = "30" if ending in ("ctrl-c", "sigterm") else "3"
    argv = [sys.executable, "-m", "apps.cli", "generate", "--scenes", "crossing", "--episodes", episodes,
            "--image-size", "96x72", "--quiet", "--shard-episodes", "1", "--out", str(out)]
    if ending == "failure":
        argv += ["--config", str(BAD / "configs" / "labeler_unknown.json")]
    # Ctrl-C as a terminal delivers it to a command in the foreground. A shell without job control
    # starts a background job (`.ci/run &`) with SIGINT ignored; pytest, and then this child, would
    # inherit that, and Python never raises KeyboardInterrupt for an ignored signal
    proc = subprocess.Popen(argv, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if ending in ("ctrl-c", "sigterm"):
        marker = tmp_path / ".data.staging" / "shards" / "00000.json"
        while proc.poll() is None and not marker.exists():
            pass
        proc.send_signal(signal.SIGINT if ending == "ctrl-c" else signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    expected = {"success": 0, "failure": 2, "ctrl-c": 130, "sigterm": 143}[ending]
    assert proc.returncode == expected and "Traceback" not in err, err
    assert not _lock_file(out).exists() and not list(tmp_path.glob(".*.lock"))
    if ending in ("ctrl-c", "sigterm"):          # the finished shards stay for --resume
        assert (tmp_path / ".data.staging" / "shards" / "00000.json").exists()


# --------------------------------------------------------------------------------- command-line options
GEN = ["generate", "--scenes", "crossing", "--episodes", "1"]
OPTION_CASES = [   # (argv, the error's words): each refused before any work, --out never created
    ([*GEN, "--workers", "0"], "argument --workers: must be >= 1, got 0"),
    ([*GEN, "--shard-episodes", "0"], "argument --shard-episodes: must be >= 1, got 0"),
    ([*GEN, "--noise", "1.5"], "argument --noise: must be in [0, 1], got 1.5"),
    ([*GEN, "--noise", "nan"], "argument --noise: must be a finite number, got 'nan'"),
    ([*GEN, "--image-size", "10x10"], "argument --image-size: expected WIDTHxHEIGHT, each 16-4096 px"),
    ([*GEN, "--image-size", "wide"], "argument --image-size: expected WIDTHxHEIGHT"),
    ([*GEN, "--policy", "vlm"], "argument --policy: invalid choice: 'vlm'"),
    ([*GEN, "--every", "0"], "argument --every: must be >= 1, got 0"),
    ([*GEN, "--max-steps", "-1"], "argument --max-steps: must be >= 0, got -1"),
    ([*GEN, "--min-visible", "2"], "argument --min-visible: must be in [0, 1], got 2.0"),
    ([*GEN, "--backend", "dask"], "argument --backend: invalid choice: 'dask'"),
    ([*GEN, "--address", "auto"], "--address 'auto' is for --backend ray"),
    (["generate", "--scenes", "crossing", "--episodes", "99999999999999999999999"],
     "argument --episodes: must be in [1, 1000000]"),
    (["generate", "--scenes", "nosuch", "--episodes", "1"], "unknown scene(s) nosuch; available: corridor"),
    (["generate", "--scenes", "", "--episodes", "1"], "--scenes: give the scenes, or --suite NAME"),
    (["evaluate", "--episodes", "0"], "argument --episodes: must be in [1, 1000000], got 0"),
    (["evaluate", "--episodes", "10000000"], "argument --episodes: must be in [1, 1000000], got 10000000"),
    (["evaluate", "--batch", "0"], "argument --batch: must be >= 1, got 0"),
    (["evaluate", "--time-limit", "-1"], "argument --time-limit: must be > 0, got -1.0"),
    (["evaluate", "--time-limit", "inf"], "argument --time-limit: must be a finite number, got 'inf'"),
    (["evaluate", "--workers", "nan"], "argument --workers: expected an integer, got 'nan'"),
    (["evaluate", "--scenes", "crossing,crossing"], "a scene is listed twice in crossing,crossing"),
    (["evaluate", "--policy", "vlm:/nonexistent/model"], "/nonexistent/model: not a model folder (no such folder)"),
    (["evaluate", "--policy", "openai:nomodel"], "expected openai:MODEL@BASE_URL"),
    (["evaluate", "--suite", "nosuch"], "argument --suite: invalid choice: 'nosuch'"),
    (["compare", "a", "b", "--alpha", "0"], "argument --alpha: must be in (0, 1), got 0.0"),
    (["compare", "a", "b", "--alpha", "1.5"], "argument --alpha: must be in [0, 1], got 1.5"),
    (["compare", "a", "b", "--correction", "bonferroni"], "argument --correction: invalid choice: 'bonferroni'"),
    (["compare", "/nonexistent/a", "/nonexistent/b"], "/nonexistent/a: cannot read metrics file"),
    (["train", "--data", "nowhere", "--epochs", "0"], "argument --epochs: must be > 0, got 0.0"),
    (["train", "--data", "nowhere", "--lr", "nan"], "argument --lr: must be a finite number, got 'nan'"),
    (["train", "--data", "nowhere", "--batch-size", "0"], "argument --batch-size: must be >= 1, got 0"),
    (["train", "--data", "nowhere", "--lora-r", "0"], "argument --lora-r: must be >= 1, got 0"),
    (["train", "--data", "nowhere", "--save-every", "-2"], "argument --save-every: must be >= 1, got -2"),
    (["train", "--data", "/nonexistent/data"], "/nonexistent/data: not a dataset folder (no such folder)"),
    (["dataset", "split", "nowhere", "--test-fraction", "0"], "argument --test-fraction: must be in (0, 1)"),
    (["dataset", "split", "/nonexistent/data"], "/nonexistent/data: not a dataset folder (no such folder)"),
    (["dataset", "frobnicate", "x"], "argument action: invalid choice: 'frobnicate'"),
    (["dataset", "export", "nowhere", "--shard-records", "0"], "argument --shard-records: must be >= 1, got 0"),
    (["label-tracks", "biwi_eth", "--width", "0"], "argument --width: must be >= 1, got 0"),
    (["label-tracks", "biwi_eth", "--hfov", "200"], "argument --hfov: must be in [10, 170] degrees, got 200.0"),
    (["label-tracks", "biwi_eth", "--robot-speed", "-1"], "argument --robot-speed: must be > 0, got -1.0"),
    (["label-tracks", "biwi_eth", "--every", "0"], "argument --every: must be >= 1, got 0"),
    (["label-tracks", "/nonexistent/tracks.txt"], "/nonexistent/tracks.txt: no such ETH/UCY file (shipped: "),
    (["label-coda", "nowhere", "--sequences", ","], "--sequences ',': names no sequence"),
    (["bench-spatial", "--labels", "/nonexistent/labels.jsonl", "--predictions", "p"],
     "/nonexistent/labels.jsonl: cannot read file (No such file or directory)"),
    (["bench-spatial", "--labels", "x", "--predictions", "y", "--limit", "0"], "argument --limit: must be >= 1"),
    (["preview", "--scene", "nosuch"], "unknown scene 'nosuch' (shipped: corridor"),
    (["preview", "--seed", "x"], "argument --seed: expected an integer, got 'x'"),
    (["replay", "/nonexistent/e.rrd", "--port", "-1"], "argument --port: must be a TCP port in [0, 65535]"),
    (["dagger", "--model", "m", "--data", "d", "--iterations", "0"], "argument --iterations: must be >= 1, got 0"),
    ([*GEN, "--overwrite", "--resume"], "argument --resume: not allowed with argument --overwrite"),
    (["train", "--data", "nowhere", "--resume", "--overwrite"], "argument --overwrite: not allowed with argument "
                                                                "--resume"),
    (["demo", "--seed", "-1"], "argument --seed: must be >= 0, got -1"),
]


@pytest.mark.parametrize("argv, words", OPTION_CASES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in OPTION_CASES])
def test_bad_options_are_refused_before_any_work(argv, words, tmp_path, capsys):
    out = ["--out", str(tmp_path / "out")] if argv[0] in ("generate", "evaluate", "train", "dataset", "label-tracks",
                                                            "label-coda", "dagger", "demo", "preview") else []
    rc, err = run_cli([*argv, *out], capsys)
    assert rc == 2, err
    assert_one_line(err, argv[0], (words,))
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("path, words", [("../outside.jsonl", "leads out of"), ("/etc/hostname", "is absolute"),
                                         (None, "is not a relative file path")])
def test_an_evaluation_folders_paths_stay_inside_it(path, words, session_metrics, tmp_path):
    from eval.results import EvaluationError, recompute_metrics

    folder = tmp_path / "eval"
    shutil.copytree(session_metrics.parent, folder)
    (tmp_path / "outside.jsonl").write_text("{}\n")
    data = _json(folder / "metrics.json")
    data["episodes"][0]["trajectory"] = path
    (folder / "metrics.json").write_text(json.dumps(data))
    with pytest.raises(EvaluationError, match=f"episodes\\[0\\]: field 'trajectory': path .* {words}"):
        recompute_metrics(folder)


# ---------------------------------------------------------------- refused resumes (issue 41, item 2)
# A run stopped part way (Ctrl-C, or train's --stop-after) and continued with one option changed:
# the one resume check (autospatial_common.run_record.check_resume) refuses it with exit 2, in one
# line naming the option with its value there and here and the command line that continues the
# run, and not one byte of what the stopped run left changes (generate's staging folder and its
# finished shards, train's checkpoints, dagger's folder), nor is anything added (--out, a lock).
GENERATE_RUN = ["generate", "--scenes", "crossing", "--episodes", "2", "--seed", "4", "--every", "3",
                "--image-size", "96x72", "--max-steps", "7", "--shard-episodes", "1", "--quiet"]
TRAIN_RUN = ["train", "--model", "tiny", "--tiny-image-size", "16", "--batch-size", "4", "--lr", "0.005",
             "--epochs", "2", "--save-every", "1", "--stop-after", "1", "--quiet"]
DAGGER_RUN = ["dagger", "--scenes", "crossing", "--iterations", "1", "--episodes", "1", "--eval-episodes", "1",
              "--time-limit", "2"]
RESUME_CASES = [   # (command, option, its new value or None for a flag, what the refusal says)
    ("generate", "--seed", "5", "seed differs (4 there, 5 now)"),
    ("generate", "--episodes", "3", "episodes differs (2 there, 3 now)"),
    ("generate", "--every", "2", "every differs (3 there, 2 now)"),
    ("generate", "--scenes", "crossing,overtaking", 'scenes differs (["crossing"] there, ["crossing", "overtaking"] '
                                                    'now)'),
    ("generate", "--image-size", "80x64", "image_size differs ([96, 72] there, [80, 64] now)"),
    ("generate", "--max-steps", "9", "max_steps differs (7 there, 9 now)"),
    ("generate", "--policy", "sfm", 'policy differs ("oracle" there, "sfm" now)'),
    ("generate", "--noise", "0.25", "noise differs (0.0 there, 0.25 now)"),
    ("generate", "--min-visible", "0.5", "labeler.min_visible differs (0.3 there, 0.5 now)"),
    ("generate", "--shard-episodes", "2", "shard_episodes differs (1 there, 2 now)"),
    ("train", "--lr", "0.004", "lr differs (0.005 there, 0.004 now)"),
    ("train", "--epochs", "3", "epochs differs (2.0 there, 3.0 now)"),
    ("train", "--batch-size", "2", "batch_size differs (4 there, 2 now)"),
    ("train", "--seed", "3", "seed differs (0 there, 3 now)"),
    ("train", "--tiny-image-size", "24",   # the patch size follows the image side
     "tiny_config.image_size differs (16 there, 24 now) (also: tiny_config.patch_size)"),
    ("train", "--downsample", "2", "downsample differs (1 there, 2 now)"),
    ("train", "--no-auto-round2", None, "auto_round2 differs (true there, false now)"),
    ("train", "--grounding-weight", "2", "grounding_weight differs (4.0 there, 2.0 now)"),
    ("dagger", "--seed", "3", "seed differs (0 there, 3 now)"),
    ("dagger", "--episodes", "2", "episodes differs (1 there, 2 now)"),
    ("dagger", "--beta", "0.25", "beta differs (0.5 there, 0.25 now)"),
    ("dagger", "--every", "3", "every differs (2 there, 3 now)"),
    ("dagger", "--eval-seed", "1500", "eval_seed differs (1000 there, 1500 now)"),
    ("dagger", "--eval-episodes", "2", "eval_episodes differs (1 there, 2 now)"),
    ("dagger", "--lr-scale", "0.5", "lr_scale differs (0.25 there, 0.5 now)"),
    ("dagger", "--time-limit", "3", "time_limit differs (2.0 there, 3.0 now)"),
]


def _with(argv: list[str], flag: str, value: str | None) -> list[str]:
    """``argv`` with ``flag`` set to ``value`` (a flag alone when None)."""
    if value is None:
        return [*argv, flag]
    if flag in argv:
        k = argv.index(flag)
        return [*argv[:k + 1], value, *argv[k + 2:]]
    return [*argv, flag, value]


@pytest.fixture(scope="module")
def stopped_generate(tmp_path_factory) -> tuple[Path, list[str], str]:
    """(root, argv, folder): a generate into root/ds interrupted at its second episode, its first
    shard finished in root/.ds.staging (the folder with its run.json); argv continues it."""
    from apps import generate

    root = tmp_path_factory.mktemp("stopped-generate")
    real = generate.run_episode

    def interrupted_at_the_second_episode(task):
        if task.index == 1:
            raise KeyboardInterrupt
        return real(task)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(generate, "run_episode", interrupted_at_the_second_episode)
        assert main([*GENERATE_RUN, "--out", str(root / "ds")]) == 130
    assert sorted(p.name for p in (root / ".ds.staging" / "shards").iterdir()) == ["00000.json", "00000.jsonl"]
    return root, [*GENERATE_RUN, "--out", "{root}/ds", "--resume"], ".ds.staging"


@pytest.fixture(scope="module")
def stopped_train(toy_dataset, tmp_path_factory) -> tuple[Path, list[str], str]:
    """(root, argv, folder): a train into root/model stopped after its first step (its checkpoint kept)."""
    root = tmp_path_factory.mktemp("stopped-train")
    argv = [*TRAIN_RUN, "--data", str(toy_dataset)]
    assert main([*argv, "--out", str(root / "model")]) == 0
    assert (root / "model" / "checkpoints" / "checkpoint-1").is_dir()
    return root, [*argv, "--out", "{root}/model", "--resume"], "model"


@pytest.fixture(scope="module")
def stopped_dagger(toy_dataset, trained_model, tmp_path_factory) -> tuple[Path, list[str], str]:
    """(root, argv, folder): a dagger into root/dagger interrupted in its first stage."""
    from apps import dagger

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    root = tmp_path_factory.mktemp("stopped-dagger")
    argv = [*DAGGER_RUN, "--model", str(trained_model[0]), "--data", str(toy_dataset)]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(dagger, "evaluate_model", interrupted)
        assert main([*argv, "--out", str(root / "dagger")]) == 130
    assert _json(root / "dagger" / "run.json")["status"] == "running"
    return root, [*argv, "--out", "{root}/dagger"], "dagger"


def _tree(root: Path) -> tuple[list[str], dict[str, bytes | str]]:
    """Every path under ``root`` (folders too) and every file's bytes."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")), snapshot(root)


# train's and dagger's cases start by training (a step; the session's trained model): slow
@pytest.mark.parametrize("command, flag, value, words", [
    pytest.param(*case, marks=[pytest.mark.slow] if case[0] != "generate" else [], id=f"{case[0]} {case[1]}")
    for case in RESUME_CASES])
def test_a_resume_with_other_options_is_refused_and_changes_nothing(command, flag, value, words, request, tmp_path,
                                                                   capsys):
    import shlex

    stopped, argv, folder = request.getfixturevalue(f"stopped_{command}")
    root = tmp_path / "run"
    shutil.copytree(stopped, root, symlinks=True)
    before = _tree(root)
    held = _json(root / folder / "run.json")
    rc, err = run_cli(_with([a.replace("{root}", str(root)) for a in argv], flag, value), capsys)
    assert rc == 2, err
    line = [*held["command_line"]]
    if command != "dagger":   # dagger continues a folder without a flag
        line.append("--resume")
    start_over = "add --overwrite" if command == "dagger" else "run it with --overwrite in place of --resume"
    assert_one_line(err, command, (f"with other settings: {words}",
                                   f"To resume it, run it with the options it was started with: {shlex.join(line)}",
                                   f"; to start over, {start_over}"))
    if "(also: " not in words:   # the case changes one option, and only that one is named
        assert "(also: " not in err
    assert _tree(root) == before


# ------------------------------------------------------------- starting over (issue 41, item 2: --overwrite)
def _overwriting(argv: list[str]) -> list[str]:
    return [a for a in argv if a != "--resume"] + ["--overwrite"]


def _refused_in_a_copy(stopped: tuple[Path, list[str], str], tmp_path: Path, flag: str, value: str, capsys
                       ) -> tuple[Path, list[str], tuple]:
    """(root, argv, tree): a copy of a stopped run in tmp_path/run, continued with ``flag`` at
    ``value``: refused, telling how to start over, and not one byte changed (the tree)."""
    folder, argv, _ = stopped
    root = tmp_path / "run"
    shutil.copytree(folder, root, symlinks=True)
    before = _tree(root)
    argv = _with([a.replace("{root}", str(root)) for a in argv], flag, value)
    rc, err = run_cli(argv, capsys)
    start_over = "run it with --overwrite in place of --resume" if "--resume" in argv else "add --overwrite"
    assert rc == 2 and f"; to start over, {start_over}" in err, err
    assert _tree(root) == before
    return root, argv, before


def test_generate_overwrite_starts_over_after_a_refused_resume(stopped_generate, tmp_path, capsys):
    from tests.support import data_files

    root, argv, before = _refused_in_a_copy(stopped_generate, tmp_path, "--seed", "5", capsys)
    rc, err = run_cli(_with(_overwriting(argv), "--scenes", "nosuch"), capsys)   # bad input deletes nothing
    assert rc == 2, err
    assert_one_line(err, "generate", ("unknown scene(s) nosuch",))
    assert _tree(root) == before
    rc, err = run_cli(_overwriting(argv), capsys)
    assert rc == 0, err
    assert sorted(p.name for p in root.iterdir()) == ["ds"]      # no staging folder, no lock left
    assert _json(root / "ds" / "run.json")["resumed"] == []
    fresh = tmp_path / "fresh"
    rc, err = run_cli(_with([*GENERATE_RUN, "--out", str(fresh)], "--seed", "5"), capsys)
    assert rc == 0, err
    assert data_files(root / "ds") == data_files(fresh)
    # a finished dataset of other options is started over too, and gives the same bytes again
    rc, err = run_cli(_with(_overwriting(argv), "--seed", "4"), capsys)
    assert rc == 0, err
    rc, err = run_cli([*GENERATE_RUN, "--out", str(fresh)], capsys)
    assert rc == 0, err
    assert data_files(root / "ds") == data_files(fresh)


def test_overwrite_is_refused_while_a_live_run_holds_the_folder(stopped_generate, tmp_path, capsys):
    stopped, argv, _ = stopped_generate
    root = tmp_path / "run"
    shutil.copytree(stopped, root, symlinks=True)
    before = _tree(root)
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from autospatial_common.files import "
                               "FolderLock; lock = FolderLock(sys.argv[1]); print('held', flush=True); time.sleep(600)",
                               str(root / "ds")], cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc, err = run_cli(_overwriting([a.replace("{root}", str(root)) for a in argv]), capsys)
        assert rc == 2, err
        assert_one_line(err, "generate", (f"is being written by another run (pid {holder.pid}, since",))
        assert {k: v for k, v in snapshot(root).items() if k != ".ds.lock"} == before[1]
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.slow
def test_train_overwrite_starts_over_after_a_refused_resume(stopped_train, tmp_path, capsys):
    root, argv, _ = _refused_in_a_copy(stopped_train, tmp_path, "--lr", "0.004", capsys)
    rc, err = run_cli(_overwriting(argv), capsys)
    assert rc == 0, err
    record = _json(root / "model" / "run.json")
    assert record["options"]["lr"] == 0.004 and record["resumed"] == []
    assert sorted(p.name for p in (root / "model" / "checkpoints").iterdir()) == ["checkpoint-1"]
    rc, err = run_cli(argv, capsys)   # the refused command now resumes the new run
    assert rc == 0, err


@pytest.mark.slow
def test_dagger_overwrite_starts_over_after_a_refused_resume(stopped_dagger, tmp_path, capsys):
    from apps import dagger

    root, argv, _ = _refused_in_a_copy(stopped_dagger, tmp_path, "--seed", "3", capsys)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    with pytest.MonkeyPatch.context() as patch:   # stopped again in its first stage: the new run's record
        patch.setattr(dagger, "evaluate_model", interrupted)
        rc, err = run_cli([*argv, "--overwrite"], capsys)
    assert rc == 130, err
    record = _json(root / "dagger" / "run.json")
    assert record["options"]["seed"] == 3 and record["resumed"] == [] and record["status"] == "running"
