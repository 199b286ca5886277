"""Training and spatial answers on a small dataset folder of simple drawn images (one red box)."""
import dataclasses
import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from labeler.dataset import seal_folder
from policy.models.tiny import TinyConfig
from tests.support import REPO_ROOT, TINY_TEST_MODEL, train_options


def batch_loss(model_dir, toy_dataset):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from policy.models.batching import collate, encode
    from policy.models.conversation import record_messages
    from policy.models.images import load_rgb

    processor = AutoProcessor.from_pretrained(model_dir)
    model = AutoModelForImageTextToText.from_pretrained(model_dir)
    records = json.loads((toy_dataset / "llava.json").read_text())[:8]
    encoded = [encode(processor, record_messages(r), load_rgb(toy_dataset / r["image"]), train=True) for r in records]
    with torch.no_grad():
        return float(model(**collate(encoded, processor.tokenizer.pad_token_id)).loss)


@pytest.mark.slow
def test_few_training_steps_lower_the_loss(trained_model, toy_dataset):
    out, summary = trained_model
    assert summary["steps"] == 10  # 20 train records / batch 4 = 5 steps per epoch, 2 epochs
    assert summary["counts"]["used"] == 20 and summary["kind"] == "tiny" and summary["trained"]
    before, after = batch_loss(out / "untrained", toy_dataset), batch_loss(out, toy_dataset)
    assert after < 0.7 * before
    assert json.loads((out / "autospatial_model.json").read_text())["name"] == "tiny-llava-onevision (fine-tuned)"
    assert not (out / "checkpoints").exists()


@pytest.mark.slow
def test_labels_keep_only_the_assistant_turns(trained_model, toy_dataset):
    from transformers import AutoProcessor

    from policy.models.batching import IGNORE_INDEX, encode
    from policy.models.conversation import record_messages
    from policy.models.images import load_rgb

    processor = AutoProcessor.from_pretrained(trained_model[0])
    record = json.loads((toy_dataset / "llava.json").read_text())[0]  # two rounds
    sample = encode(processor, record_messages(record), load_rgb(toy_dataset / record["image"]), train=True)
    kept = sample.labels != IGNORE_INDEX
    text = processor.tokenizer.decode(sample.input_ids[kept])
    answers = [t["value"] for t in record["conversations"][1::2]]
    assert text == "".join(f"{a}<|im_end|>\n" for a in answers)
    assert not (sample.input_ids[kept] == processor.image_token_id).any()
    assert (sample.input_ids == processor.image_token_id).sum() > 0


@pytest.mark.slow
def test_truncation_never_cuts_image_tokens(trained_model, toy_dataset):
    from transformers import AutoProcessor

    from policy.models.batching import encode
    from policy.models.conversation import record_messages
    from policy.models.images import load_rgb

    processor = AutoProcessor.from_pretrained(trained_model[0])
    record = json.loads((toy_dataset / "llava.json").read_text())[0]
    messages, image = record_messages(record), load_rgb(toy_dataset / record["image"])
    full = encode(processor, messages, image, train=True)
    last_image = int((full.input_ids == processor.image_token_id).nonzero().max())
    cut = encode(processor, messages, image, train=True, max_length=last_image + 5)
    assert len(cut) == last_image + 5 and torch.equal(cut.input_ids, full.input_ids[: last_image + 5])
    with pytest.raises(ValueError, match="image tokens are never truncated"):
        encode(processor, messages, image, train=True, max_length=last_image)


@pytest.mark.slow
def test_resume_continues_to_the_same_model(toy_dataset, tmp_path, trained_model):
    from safetensors.torch import load_file

    from policy.train import train

    out = tmp_path / "resumed"
    first = train(train_options(toy_dataset, out, stop_after=4), progress=False)
    assert first["stopped"] and first["steps"] == 4 and (out / "checkpoints").is_dir()
    with pytest.raises(FileExistsError, match="--resume"):
        train(train_options(toy_dataset, out), progress=False)
    with pytest.raises(ValueError, match=r"other settings: lr differs \(0.005 there, 0.001 now\)"):
        train(train_options(toy_dataset, out, resume=True, lr=1e-3), progress=False)
    final = train(train_options(toy_dataset, out, resume=True), progress=False)
    assert final["steps"] == 10
    a, b = load_file(out / "model.safetensors"), load_file(trained_model[0] / "model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_mixing_options_select_records(toy_dataset):
    from labeler.dataset import load_dataset
    from policy.train.data import select_records

    records, _ = load_dataset(toy_dataset)
    chosen, counts = select_records(records, train_options(toy_dataset, "unused", manual=2).resolved())
    manual_train = sum(1 for r in records if r.label["split"] == "train" and r.label["round2"] == "manual")
    assert counts["manual_available"] == manual_train == 4 and counts["manual_used"] == 2 and counts["used"] == 20
    # manual round 2 kept only for the 2 chosen; automatic round 2 kept
    assert counts["with_round2"] == 2 + sum(1 for r in records if r.label["split"] == "train"
                                            and r.label["round2"] == "automatic")
    _, no_auto = select_records(records, train_options(toy_dataset, "unused", manual=0, auto_round2=False).resolved())
    assert no_auto["with_round2"] == 0
    down, down_counts = select_records(records, train_options(toy_dataset, "unused", manual=0, downsample=3).resolved())
    again, _ = select_records(records, train_options(toy_dataset, "unused", manual=0, downsample=3).resolved())
    assert 0 < down_counts["used"] < 20 and [r["id"] for r in down] == [r["id"] for r in again]


def test_downsampling_empty_records_keeps_those_where_the_expert_turns_to_its_goal():
    """Records without a marked pedestrian are thinned out, except where the goal is beside the
    robot, out of view or behind it: those teach the turn back to a lost goal."""
    from types import SimpleNamespace

    from policy.train import TrainOptions
    from policy.train.data import goal_off_course, select_records

    goals = [{"where": "in_view", "zone": "front"}, {"where": "in_view", "zone": "slightly_left"},
             {"where": "in_view", "zone": "right"}, {"where": "behind_left", "zone": None},
             {"where": "out_of_view_right", "zone": None}]
    records = []
    for i in range(200):
        goal = goals[i % len(goals)]
        rid = f"r-{i:03d}"
        records.append(SimpleNamespace(id=rid, label={"split": "train", "round2": "automatic", "pedestrians": [],
                                                      "goal": goal},
                                       llava={"id": rid, "conversations": [{}, {}, {}, {}]}))
    chosen, _ = select_records(records, TrainOptions(data="d", model="tiny", out="o", downsample_empty=4).resolved())
    kept = {c["id"] for c in chosen}
    turning = {r.id for r in records if goal_off_course(r.label)}
    assert len(turning) == 120 and turning <= kept      # in_view right, behind, out of view: all kept
    ahead_kept = len(kept - turning)
    assert 10 <= ahead_kept <= 35                       # about one in 4 of the 80 with the goal ahead
    assert not goal_off_course({}) and not goal_off_course({"goal": {"where": "in_view", "zone": "front"}})


@pytest.mark.slow
def test_answer_spatial_asks_the_test_records(trained_model, toy_dataset, tmp_path):
    from policy.models.spatial_answers import answer_spatial

    out = tmp_path / "pred.jsonl"
    predictions = answer_spatial(trained_model[0], toy_dataset, "test", out=out, max_new_tokens=24, progress=False)
    test_ids = [json.loads(line)["id"] for line in (toy_dataset / "labels.jsonl").read_text().splitlines()
                if json.loads(line)["split"] == "test"]
    assert [p["id"] for p in predictions] == test_ids
    assert all(isinstance(p["answer"], str) and p["answer"] for p in predictions)
    assert [json.loads(line) for line in out.read_text().splitlines()] == predictions
    assert len(answer_spatial(trained_model[0], toy_dataset, "test", limit=1, max_new_tokens=4, progress=False)) == 1


@pytest.mark.slow
def test_mirror_asks_on_the_flipped_image_and_bench_spatial_scores_it(trained_model, toy_dataset, tmp_path, capsys):
    """answer_spatial(mirror=True) gives what the model answers for a copy of the dataset whose
    images were flipped on disk and whose questions were mirrored; bench-spatial --mirror scores
    those answers against the mirrored labels."""
    import shutil

    from apps.cli import main
    from labeler.mirror import mirror_text
    from policy.models.spatial_answers import answer_spatial

    flipped = tmp_path / "flipped"
    shutil.copytree(toy_dataset, flipped)
    for path in (flipped / "images").glob("*.png"):
        image = cv2.imread(str(path))
        cv2.imwrite(str(path), image[:, ::-1])
    llava = json.loads((flipped / "llava.json").read_text())
    for item in llava:
        item["conversations"][0]["value"] = mirror_text(item["conversations"][0]["value"])
    (flipped / "llava.json").write_text(json.dumps(llava))
    seal_folder(flipped, {k: v for k, v in json.loads((toy_dataset / "manifest.json").read_text()).items()
                          if k not in ("files", "counts")})
    mirrored = answer_spatial(trained_model[0], toy_dataset, "test", max_new_tokens=24, progress=False, mirror=True)
    assert mirrored == answer_spatial(trained_model[0], flipped, "test", max_new_tokens=24, progress=False)

    out = tmp_path / "scores.json"
    assert main(["bench-spatial", "--labels", str(toy_dataset / "labels.jsonl"), "--model", str(trained_model[0]),
                 "--mirror", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "On the mirrored images" in printed and "mirrored minus as is: overall" in printed
    scores = json.loads(out.read_text())
    by_id = {row["id"]: row for row in scores["mirrored"]["items"] if row["aspect"] == "zone"}
    original = {row["id"]: row for row in scores["items"] if row["aspect"] == "zone"}
    assert by_id.keys() == original.keys() and by_id
    flip = {"left": "right", "slightly_left": "slightly_right", "front": "front",
            "slightly_right": "slightly_left", "right": "left"}
    assert all(by_id[i]["label"] == flip[original[i]["label"]] for i in by_id)


@pytest.mark.slow
def test_train_cli_reports_bad_input(tmp_path):
    run = subprocess.run([sys.executable, "-m", "apps.cli", "train", "--data", str(tmp_path / "none"),
                          "--out", str(tmp_path / "m")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "not a dataset folder" in run.stderr


@pytest.mark.slow
def test_lora_run_saves_a_merged_model_and_its_adapter(toy_dataset, tmp_path):
    from transformers import AutoModelForImageTextToText

    from policy.train import train

    out = tmp_path / "lora"
    summary = train(train_options(toy_dataset, out, lora=True, lora_r=4, lora_alpha=8, epochs=1.0, lr=1e-2),
                    progress=False)
    assert summary["options"]["lora"] and summary["steps"] == 5
    assert (out / "adapter" / "adapter_config.json").is_file()
    merged = AutoModelForImageTextToText.from_pretrained(out)
    assert not any("lora" in name for name, _ in merged.named_parameters())
    assert batch_loss(out, toy_dataset) < batch_loss(out / "untrained", toy_dataset)


@pytest.mark.slow
def test_the_trained_model_records_its_kernel_path(trained_model):
    """The marker names the arithmetic the weights came from: another instruction set gives other
    weights from the same data (docs/RESULTS.md), so the path must follow the one in use."""
    from policy.models.tiny import read_marker
    from policy.train.trainer import kernel_path

    model_dir, _ = trained_model
    here = f"torch {torch.__version__}, CPU {torch.backends.cpu.get_cpu_capability()}"
    assert read_marker(model_dir)["kernels"] == kernel_path("cpu") == here
    held = subprocess.run([sys.executable, "-c",
                           "from policy.train.trainer import kernel_path; print(kernel_path('cpu'))"],
                          capture_output=True, text=True, timeout=120, cwd=REPO_ROOT,
                          env={**os.environ, "ATEN_CPU_CAPABILITY": "default"})
    assert held.returncode == 0, held.stderr
    assert held.stdout.strip() == f"torch {torch.__version__}, CPU DEFAULT"


@pytest.mark.slow
def test_the_trained_model_marks_and_drives_with_its_datasets_rule(trained_model):
    """The policy boxes the pedestrians the training images boxed: the dataset's min_visible."""
    from policy.models.tiny import read_marker
    from policy.models.vlm import VLMConfig, VLMPolicy

    model_dir, _ = trained_model
    assert read_marker(model_dir)["labeler"] == {"min_visible": 0.55, "max_marked": 3}
    camera = {"K": [[16.0, 0, 16.0], [0, 16.0, 12.0], [0, 0, 1]], "width": 32, "height": 24,
              "T_robot_camera": [[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.0], [0, 0, 0, 1]]}
    peds = [{"id": i, "bbox": [4 + 10 * i, 6, 9 + 10 * i, 20], "visible_fraction": f, "position": [4.0 + i, 0.0],
             "velocity": [0.0, 0.0]} for i, f in enumerate((0.9, 0.4))]
    info = {"camera": camera, "pedestrians": peds, "dt": 0.2}
    obs = {"image": np.full((24, 32, 3), 200, np.uint8), "goal": np.array([6.0, 0.0], np.float32),
           "velocity": np.zeros(2, np.float32)}
    stored = VLMPolicy(model_dir, VLMConfig(decision_period=1, max_new_tokens=2)).act(obs, info)
    assert "One pedestrian is marked, in the red box." in stored.prompt
    loose = VLMPolicy(model_dir, VLMConfig(decision_period=1, max_new_tokens=2, min_visible=0.3)).act(obs, info)
    assert "2 pedestrians are marked" in loose.prompt


@pytest.mark.slow
def test_each_record_is_encoded_once_per_run_and_reusing_it_changes_nothing(toy_dataset, tmp_path, trained_model,
                                                                             monkeypatch):
    """The collator keeps each record's encoding for the later epochs; without the cache (a zero
    budget: every record encoded again each epoch) the run gives the same model, bit for bit."""
    from safetensors.torch import load_file

    import policy.models.batching
    import policy.train.data
    from policy.train import train

    calls = []
    real = policy.models.batching.encode
    monkeypatch.setattr(policy.models.batching, "encode", lambda *a, **k: calls.append(k["where"]) or real(*a, **k))
    train(train_options(toy_dataset, tmp_path / "cached"), progress=False)
    assert len(calls) == 20 and len(set(calls)) == 20     # 20 records, 2 epochs: each encoded once
    calls.clear()
    monkeypatch.setattr(policy.train.data, "ENCODED_CACHE_BYTES", 0)
    train(train_options(toy_dataset, tmp_path / "uncached"), progress=False)
    assert len(calls) == 40 and len(set(calls)) == 20
    models = [load_file(folder / "model.safetensors")
              for folder in (tmp_path / "cached", tmp_path / "uncached", trained_model[0])]
    assert all(m.keys() == models[0].keys() and all(torch.equal(m[k], models[0][k]) for k in m) for m in models)


@pytest.mark.slow
def test_records_that_cannot_fit_are_skipped_and_counted(toy_dataset, tmp_path):
    """max_length below the image tokens: every record is skipped (listed once per epoch), every
    micro-batch is empty, and the Trainer's steps leave the weights as they were."""
    from safetensors.torch import load_file

    from policy.train import train

    out = tmp_path / "short"
    summary = train(train_options(toy_dataset, out, max_length=8), progress=False)
    assert summary["steps"] == 10 and summary["skipped_records"] == 40 and summary["first_loss"] is None
    lines = (out / "skipped_records.txt").read_text().splitlines()
    assert len(lines) == 40 and all("image tokens are never truncated" in line for line in lines)
    assert sorted({line.split(":")[0] for line in lines}) == [f"toy-{i:03d}" for i in range(24) if i % 6]
    a, b = load_file(out / "model.safetensors"), load_file(out / "untrained" / "model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.slow
def test_two_processes_train_data_parallel(toy_dataset, tmp_path):
    """torchrun, 2 CPU processes (DDP over gloo): each takes whole micro-batches in turn, so an
    epoch of 5 micro-batches is 3 steps; process 0 alone writes the log and the model."""
    script = tmp_path / "run.py"
    script.write_text("import json, sys\nfrom policy.train import TrainOptions, train\n"
                      "summary = train(TrainOptions(**json.loads(sys.argv[1])), progress=False)\n"
                      "print('SUMMARY', json.dumps({'steps': summary['steps'], 'main': 'process' not in summary}))\n")
    out = tmp_path / "ddp"
    opts = dataclasses.asdict(train_options(toy_dataset, out, device="cpu"))
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                          str(script), json.dumps(opts)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    results = sorted(line for line in run.stdout.splitlines() if line.startswith("SUMMARY"))
    assert results == ['SUMMARY {"steps": 6, "main": false}', 'SUMMARY {"steps": 6, "main": true}']
    rows = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6] and rows[-1]["micro"] == 6
    assert json.loads((out / "autospatial_model.json").read_text())["steps"] == 6
    assert batch_loss(out, toy_dataset) < batch_loss(out / "untrained", toy_dataset)


def test_answer_weights_weigh_grounding_and_action_tokens_and_otherwise_are_the_models_own_loss(toy_dataset, tmp_path):
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from policy.actions import ALL_ACTIONS
    from policy.models.batching import IGNORE_INDEX, collate, encode
    from policy.models.conversation import record_messages
    from policy.models.images import load_rgb
    from policy.models.prompts import grounding_phrases
    from policy.models.tiny import build_tiny_model
    from policy.train.trainer import answer_loss, answer_token_weights

    # the tiny default vocabulary, where every action phrase is one token (TINY_TEST_MODEL's 400 split them)
    records = json.loads((toy_dataset / "llava.json").read_text())
    out = build_tiny_model(tmp_path / "tiny", [t["value"] for r in records for t in r["conversations"]],
                           dataclasses.replace(TINY_TEST_MODEL, vocab_size=TinyConfig().vocab_size))
    processor = AutoProcessor.from_pretrained(out)
    model = AutoModelForImageTextToText.from_pretrained(out)
    # records with a round 2: their answers hold a final action
    records = [r for r in records if len(r["conversations"]) > 2][:4]
    assert len(records) == 4
    batch = collate([encode(processor, record_messages(r), load_rgb(toy_dataset / r["image"]), train=True)
                     for r in records], processor.tokenizer.pad_token_id)
    with torch.no_grad():
        outputs = model(**batch)
    vocab = outputs.logits.shape[-1]
    weights = answer_token_weights(processor, vocab, 5.0, 3.0)
    # the weighted answer tokens are exactly those that are one whole grounding or action phrase
    phrases, actions = set(grounding_phrases()), {a.phrase() for a in ALL_ACTIONS}
    answer_tokens = batch["labels"][batch["labels"].ne(IGNORE_INDEX)].tolist()

    def texts(weight):
        return {processor.tokenizer.decode([t]).strip() for t in answer_tokens if weights[t] == weight}

    assert texts(5.0) and texts(5.0) <= phrases and not texts(1.0) & (phrases | actions)
    assert texts(3.0) and texts(3.0) <= actions
    # weights all 1, or none: exactly the causal LM loss the model computes itself over every position
    with torch.no_grad():
        ones = float(answer_loss(model, batch, token_weights=torch.ones(vocab)))
        plain = float(answer_loss(model, batch))
    assert ones == pytest.approx(float(outputs.loss), rel=1e-5)
    assert plain == pytest.approx(float(outputs.loss), rel=1e-5)
    # weighted: a weighted mean over the label tokens, grounding tokens counting five times, actions three
    target, logits = batch["labels"][:, 1:], outputs.logits[:, :-1]
    mask = target.ne(IGNORE_INDEX)
    per_token = torch.nn.functional.cross_entropy(logits[mask], target[mask], reduction="none")
    w = weights[target[mask]]
    assert 0 < int((w == 5.0).sum()) and 0 < int((w == 3.0).sum()) and int((w == 1.0).sum()) > 0
    expected = float((per_token * w).sum() / w.sum())
    with torch.no_grad():
        weighted = float(answer_loss(model, batch, token_weights=weights))
    assert weighted == pytest.approx(expected, rel=1e-5)
    assert expected != pytest.approx(float(outputs.loss), rel=1e-3)


@pytest.mark.slow
def test_the_grounding_and_action_weights_default_to_4_for_tiny_and_1_for_a_checkpoint(trained_model, toy_dataset,
                                                                                       tmp_path):
    from policy.train import TrainOptions

    out, _ = trained_model
    saved = json.loads((out / "autospatial_model.json").read_text())["options"]
    assert saved["grounding_weight"] == 4.0 and saved["action_weight"] == 4.0
    checkpoint = TrainOptions(data=str(toy_dataset), model=str(out), out=str(tmp_path / "m")).resolved()
    assert checkpoint.grounding_weight == 1.0 and checkpoint.action_weight == 1.0
    with pytest.raises(ValueError, match="grounding_weight"):
        train_options(toy_dataset, tmp_path / "bad", grounding_weight=-2.0).resolved()
    with pytest.raises(ValueError, match="action_weight"):
        train_options(toy_dataset, tmp_path / "bad", action_weight=-1.0).resolved()
