"""The dataset folder of SPEC section 8: ``llava.json``, ``labels.jsonl``, ``images/``, ``manifest.json``.

Records are built by :func:`build_record` (pure: text from a ``random.Random`` seeded by the
dataset seed and the record id, so the text of a record does not depend on the order or the
process that built it) and written by :class:`DatasetWriter` in the order they were added.

Text-only records (sources without images, e.g. ETH/UCY): the llava record has no ``image`` key
and no ``<image>`` token (the LLaVA convention for text-only samples), labels.jsonl has
``"image": null``, the folder has no ``images/``, and the question gives the pedestrians'
recent robot-frame positions.
"""
from __future__ import annotations

import json
import random
import shutil
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from autospatial_common.files import read_jsonl

from labeler import vocab, vqa
from labeler.annotations import Round2
from labeler.config import LabelerConfig
from labeler.labelling import LabelledFrame
from labeler.marking import draw_marks

FORMAT = "autospatial-vqa/1"
OWN_ENTRIES = {"llava.json", "labels.jsonl", "manifest.json", "images", "stats.md", "stats.png"}
LABEL_ASPECTS = ("zone", "distance_bin", "direction", "prediction", "interaction")


def program_version() -> str:
    try:
        return metadata.version("autospatial-sim")
    except metadata.PackageNotFoundError:
        return "unknown"


@dataclass
class Record:
    """One dataset record: the llava.json entry and its labels.jsonl entry."""

    llava: dict[str, Any]
    label: dict[str, Any]

    @property
    def id(self) -> str:
        return self.llava["id"]


def record_rng(seed: int, record_id: str) -> random.Random:
    """The template RNG of one record (string seeds hash with SHA-512: stable across runs)."""
    return random.Random(f"{seed}/{record_id}")


def automatic_round2(lf: LabelledFrame, action: str) -> Round2:
    """Round 2 from ground truth: the groups of the marked pedestrians, the given action, and an
    explanation from the planner's reason where the frame has one (else the riskiest pedestrian)."""
    reason = lf.frame.reason
    if reason is not None:
        explanation = vqa.reason_explanation(reason, lf.pedestrians, action, lf.in_view_ids, lf.goal)
    else:
        explanation = vqa.automatic_explanation(lf.pedestrians, action)
    return Round2(vqa.groups_sentence(lf.pedestrians), action, explanation, "automatic")


def _reason_entry(reason: dict[str, Any], lf: LabelledFrame) -> dict[str, Any]:
    colour = next((p.color for p in lf.pedestrians if reason.get("kind") == "pedestrian"
                   and p.track_id == reason.get("id")), None)
    return {"kind": reason.get("kind"), "id": reason.get("id"), "relation": reason.get("relation"), "color": colour}


def _thin(points: tuple, keep: int = 4) -> tuple:
    """At most ``keep`` evenly spaced points of a track, oldest and newest included."""
    if len(points) <= keep:
        return points
    picks = np.linspace(0, len(points) - 1, keep).round().astype(int)
    return tuple(points[i] for i in picks)


def build_record(lf: LabelledFrame, record_id: str, source: str, episode: str, seed: int,
                 image: bool = True, round2: Round2 | None = None, **label_extra: Any) -> Record:
    """The llava and labels entries of one labelled frame (see the module docstring)."""
    rng = record_rng(seed, record_id)
    colours = [p.color for p in lf.pedestrians]
    tracks = None if image else {p.color: _thin(p.history or (p.position,)) for p in lf.pedestrians}
    question = vqa.round1_question(colours, rng.randrange(len(vqa.ROUND1_QUESTIONS)), image=image, tracks=tracks)
    conversations = [{"from": "human", "value": question},
                     {"from": "gpt", "value": vqa.round1_answer(lf.pedestrians, rng)}]
    if round2 is not None:
        groups = round2.groups or (vqa.groups_sentence(lf.pedestrians) if any(
            p.group is not None for p in lf.pedestrians) else "Not annotated.")
        explanation = round2.explanation or vqa.automatic_explanation(lf.pedestrians, round2.final_action)
        # A manual answer was written without the goal, so its question does not state it.
        goal = lf.goal if round2.origin != "manual" else None
        conversations += [{"from": "human", "value": vqa.round2_question(rng, goal)},
                          {"from": "gpt", "value": vqa.round2_answer(groups, round2.final_action, explanation)}]
    image_rel = f"images/{record_id}.jpg" if image else None
    llava: dict[str, Any] = {"id": record_id}
    if image_rel:
        llava["image"] = image_rel
    llava["conversations"] = conversations
    label = {
        "id": record_id, "image": image_rel, "source": source, "episode": episode,
        "frame": lf.frame.frame_id, "t": round(float(lf.frame.time), 4),
        **label_extra,
        "pedestrians": [p.to_dict() for p in lf.pedestrians],
        "action": round2.final_action if round2 else None,
        "round2": round2.origin if round2 else None,
    }
    # Only frames that know them (simulated ones) get these keys: other sources' files stay as they were.
    if lf.goal is not None:
        label["goal"] = {**lf.goal, "distance_m": round(lf.goal["distance_m"], 3)}
    if lf.frame.reason is not None and round2 is not None and round2.origin == "automatic":
        label["reason"] = _reason_entry(lf.frame.reason, lf)  # it explains the automatic action only
    return Record(llava, label)


def save_training_image(path: Path, image_rgb: np.ndarray, lf: LabelledFrame, quality: int = 90) -> None:
    """The JPEG training image: the frame with each marked pedestrian's box in its colour."""
    import cv2

    marked = [({"bbox": p.bbox}, p.color) for p in lf.pedestrians]
    boxed = draw_marks(np.asarray(image_rgb, dtype=np.uint8), marked)
    # 4:4:4 (no chroma subsampling): thin colour outlines keep their colour.
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(boxed, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {path}")
    path.write_bytes(data.tobytes())


def prepare_out_dir(out: Path, images: bool = True) -> Path:
    """Create ``out`` (or empty a previous dataset folder there); refuse a folder with other files."""
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"{out}: output path exists and is not a folder")
        foreign = sorted(p.name for p in out.iterdir() if p.name not in OWN_ENTRIES)
        if foreign:
            raise ValueError(f"{out}: output folder holds files that are not a dataset's ({', '.join(foreign[:5])}); "
                             "choose an empty or new folder")
        for name in OWN_ENTRIES:
            target = out / name
            if target.is_dir():
                shutil.rmtree(target)
            elif target.exists():
                target.unlink()
    out.mkdir(parents=True, exist_ok=True)
    if images:
        (out / "images").mkdir()
    return out


def count_labels(labels: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Record, pedestrian and per-class counts of labels.jsonl entries (for manifests and stats)."""
    labels = list(labels)
    counts: dict[str, Any] = {
        "records": len(labels),
        "pedestrians": sum(len(e["pedestrians"]) for e in labels),
        "records_with_round2": sum(1 for e in labels if e.get("round2")),
        "round2": dict(sorted(Counter(e["round2"] for e in labels if e.get("round2")).items())),
    }
    tables = {"zone": vocab.ZONE_CODES, "distance_bin": vocab.DISTANCE_CODES, "direction": vocab.DIRECTION_CODES,
              "prediction": vocab.PREDICTION_CODES, "interaction": vocab.INTERACTION_CODES}
    for aspect, codes in tables.items():
        c = Counter(p[aspect] for e in labels for p in e["pedestrians"])
        counts[aspect] = {code: c.get(code, 0) for code in codes}
    counts["action"] = dict(sorted(Counter(e["action"] for e in labels if e.get("action")).items()))
    if any("split" in e for e in labels):
        # records without a split count as null (a merge of a split and an unsplit folder)
        counts["split"] = dict(sorted(Counter(e.get("split") for e in labels).items(), key=lambda kv: str(kv[0])))
    return counts


def _write_json_lines_array(path: Path, items: list[dict[str, Any]]) -> None:
    body = ",\n".join(json.dumps(item, ensure_ascii=False) for item in items)
    path.write_text("[\n" + body + "\n]\n" if items else "[]\n", encoding="utf-8")


def write_files(out: Path, records: list[Record], manifest: dict[str, Any]) -> dict[str, Any]:
    """Write llava.json, labels.jsonl and manifest.json (with counts) into ``out``."""
    ids = [r.id for r in records]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise ValueError(f"duplicate record id {dup!r}")
    _write_json_lines_array(out / "llava.json", [r.llava for r in records])
    with open(out / "labels.jsonl", "w", encoding="utf-8") as fh:
        for r in records:
            fh.write(json.dumps(r.label, ensure_ascii=False) + "\n")
    manifest = {"format": FORMAT, "program": "autospatial-sim", "version": program_version(), **manifest,
                "counts": count_labels(r.label for r in records),
                "vocabulary": {aspect: dict(table) for aspect, table in vocab.PHRASES.items()}}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return manifest


class DatasetWriter:
    """Collects the records of one dataset folder (whose images are already written into
    ``out/images``) and writes its files; ``labeler.pipeline`` fills it."""

    def __init__(self, out: str | Path, source: str, seed: int, config: LabelerConfig,
                 text_only: bool = False, jpeg_quality: int = 90) -> None:
        self.out = prepare_out_dir(Path(out), images=not text_only)
        self.source, self.seed, self.config = source, int(seed), config
        self.text_only, self.jpeg_quality = text_only, jpeg_quality
        self.records: list[Record] = []

    def extend(self, records: Iterable[Record]) -> None:
        """Records built elsewhere (e.g. worker processes that wrote their images into ``out``)."""
        self.records.extend(records)

    def finish(self, **manifest: Any) -> dict[str, Any]:
        """Write the folder's files; ``manifest`` adds source-specific entries."""
        base = {"source": self.source, "seed": self.seed, "text_only": self.text_only,
                "configuration": {"labeler": self.config.to_dict(), **manifest.pop("configuration", {})}}
        return write_files(self.out, self.records, {**base, **manifest})


def load_dataset(folder: str | Path) -> tuple[list[Record], dict[str, Any]]:
    """Records (llava + labels, matched by id) and the manifest of a dataset folder."""
    folder = Path(folder)
    paths = {name: folder / name for name in ("llava.json", "labels.jsonl", "manifest.json")}
    for name, path in paths.items():
        if not path.is_file():
            raise ValueError(f"{folder}: not a dataset folder ({name} missing)")
    try:
        llava = json.loads(paths["llava.json"].read_text(encoding="utf-8"))
        manifest = json.loads(paths["manifest.json"].read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise ValueError(f"{folder}: malformed JSON: {err}") from None
    labels = {entry["id"]: entry for _, entry in read_jsonl(paths["labels.jsonl"])}
    records = []
    for item in llava:
        if item["id"] not in labels:
            raise ValueError(f"{paths['labels.jsonl']}: no entry for record {item['id']!r}")
        records.append(Record(item, labels[item["id"]]))
    return records, manifest
