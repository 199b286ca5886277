"""The VLM policy: an image-text-to-text model (LLaVA-OneVision by default) drives the robot.

Each decision: the pedestrians worth naming are picked and colour-boxed with ``labeler.marking``
(the same rule and colours as the training images), the model answers the round-1 question of
the dataset (perception, prediction, interaction, reasoning), then the round-2 question (groups,
final action, explanation), in one conversation. The round-2 question states the robot's goal
exactly as a simulated record of the same frame does (the labeler's ``ground_goal`` with the
frame's camera), since the action to learn depends on it. The final action is parsed into the closed
vocabulary; an answer without one becomes stop and is flagged invalid.

One frame, not a history: the renderer turns each pedestrian's body to face its walking
direction and shows a neutral standing pose when it stands still, so one frame carries the
direction of motion; the dataset records hold one image each, so training and closed-loop
inputs match; and a history would multiply the image tokens (and the decision time) by its
length.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from labeler import vqa
from labeler.config import LabelerConfig
from labeler.grounding import ground_goal
from labeler.marking import PALETTE, draw_marks, select_marked
from labeler.model import Camera
from policy.actions import parse_action
from policy.answer import parse_answer
from policy.base import Decision, Policy
from policy.conversation import user_message
from policy.prompts import system_prompt

# The round-2 template the policy asks: one of labeler.vqa.ROUND2_QUESTIONS, which dataset records
# draw from at random, so the model has been trained on this wording.
ROUND2_TEMPLATE = 0


def frame_goal(observation: Mapping[str, Any], info: Mapping[str, Any],
               config: LabelerConfig | None = None) -> dict[str, Any]:
    """The goal (``observation["goal"]``, robot frame) grounded by the labeler's own rule with the
    frame's camera (``info["camera"]``), as the dataset grounds a simulated record's goal."""
    if not info.get("camera"):
        raise ValueError("the goal's zone needs info['camera'] (K, width, height, T_robot_camera); "
                         "or leave the goal out (with_goal=False)")
    return ground_goal(np.asarray(observation["goal"], dtype=float), Camera.from_info(info["camera"]), config)


def at_size(image: np.ndarray, pedestrians: list, size: list[int] | None) -> tuple[np.ndarray, list]:
    """The camera image resized to (width, height) `size`, with the boxes scaled to match, so the
    colour boxes are as thick relative to the image as in the training images."""
    height, width = image.shape[:2]
    if not size or (width, height) == tuple(size):
        return image, list(pedestrians)
    import cv2

    sx, sy = size[0] / width, size[1] / height
    resized = cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA)
    scaled = [{**p, "bbox": None if p.get("bbox") is None else
               [p["bbox"][0] * sx, p["bbox"][1] * sy, p["bbox"][2] * sx, p["bbox"][3] * sy]} for p in pedestrians]
    return resized, scaled


@dataclass(frozen=True)
class VLMConfig:
    """How the VLM policy asks and decides (SI units; None = from the model folder or the default).

    ``min_visible``, ``max_marked`` and the zone / distance bins come from the labeler settings the
    model was trained with (stored in its folder by ``train``), so closed-loop images carry the same
    boxes as the training images; set them here only to override that.
    """

    decision_period: int = 5        # env steps between decisions; the action is held in between
    max_new_tokens: int = 384
    rounds: int = 2                 # 2: the dataset's two questions; 1: one question (vanilla models)
    with_goal: bool = True          # state the goal in round 2, as simulated records do
    device: str | None = None       # torch device (default: cuda if available, else cpu)
    dtype: str | None = None        # default: bf16 on CUDA, fp32 on CPU
    do_sample: bool = False         # greedy by default
    temperature: float = 1.0
    min_visible: float | None = None
    max_marked: int | None = None

    def __post_init__(self) -> None:
        if self.rounds not in (1, 2):
            raise ValueError(f"VLMConfig.rounds must be 1 or 2, got {self.rounds}")
        if int(self.decision_period) < 1 or int(self.max_new_tokens) < 1:
            raise ValueError("VLMConfig.decision_period and max_new_tokens must be >= 1")
        if not (self.temperature > 0 and math.isfinite(self.temperature)):
            raise ValueError(f"VLMConfig.temperature must be a finite number > 0, got {self.temperature}")
        if self.min_visible is not None and not 0.0 <= self.min_visible <= 1.0:
            raise ValueError(f"VLMConfig.min_visible must be in [0, 1], got {self.min_visible}")
        if self.max_marked is not None and not 1 <= self.max_marked <= len(PALETTE):
            raise ValueError(f"VLMConfig.max_marked must be in [1, {len(PALETTE)}], got {self.max_marked}")


class VLMPolicy(Policy):
    """Drives the robot with a local image-text-to-text model (see the module docstring and
    :class:`VLMConfig`). ``with_goal=False`` asks the question of records without a goal (CODa,
    manual annotations), e.g. for vanilla experiments; ``rounds=1`` asks one question for all five
    parts (for vanilla models)."""

    name = "vlm"

    def __init__(self, model_dir: str | Path, config: VLMConfig | None = None, limits: Any = None) -> None:
        config = config or VLMConfig()
        super().__init__(decision_period=config.decision_period, limits=limits)
        from policy.generation import load_model
        from policy.tiny import read_marker

        self.config = config
        self.model_dir = Path(model_dir)
        self.loaded = load_model(self.model_dir, device=config.device, dtype=config.dtype)
        self.model_name = self.loaded.name
        marker = read_marker(self.model_dir)
        self.image_size = marker.get("image_size")  # boxes are drawn at the training images' size
        labeler = LabelerConfig.from_dict(marker["labeler"], source=f"{self.model_dir}: labeler settings") \
            if marker.get("labeler") else LabelerConfig()
        overrides = {k: v for k, v in (("min_visible", config.min_visible), ("max_marked", config.max_marked))
                     if v is not None}
        self.labeler = dataclasses.replace(labeler, **overrides) if overrides else labeler
        self.system = system_prompt() if self.loaded.system_prompt else None

    def _ask(self, messages: list[dict[str, Any]], image: np.ndarray) -> str:
        from policy.generation import generate_batch

        c = self.config
        return generate_batch(self.loaded, [messages], [image], max_new_tokens=c.max_new_tokens,
                              do_sample=c.do_sample, temperature=c.temperature)[0]

    def decide(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Decision:
        image, pedestrians = at_size(np.asarray(observation["image"], dtype=np.uint8),
                                     info.get("pedestrians", []), self.image_size)
        marked = select_marked(pedestrians, self.labeler.min_visible, self.labeler.max_marked)
        image = draw_marks(image, marked)
        colours = [colour for _, colour in marked]
        question = vqa.round1_question(colours, template=0, image=False)
        goal = frame_goal(observation, info, self.labeler) if self.config.with_goal else None
        # Exactly the question of a dataset record of this frame (template ROUND2_TEMPLATE).
        follow_up = vqa.round2_question(goal=goal, template=ROUND2_TEMPLATE)
        if self.config.rounds == 1:
            where = vqa.goal_sentence(goal) if goal is not None else ""
            question = f"{question} {where} Then choose the robot's final action and explain it.".replace("  ", " ")
        messages = ([{"role": "system", "content": self.system}] if self.system else []) + [
            user_message(question, image=True)]
        first = self._ask(messages, image)
        texts, prompts = [first], [question]
        if self.config.rounds == 2:
            messages += [{"role": "assistant", "content": first}, user_message(follow_up, image=False)]
            texts.append(self._ask(messages, image))
            prompts.append(follow_up)
        parts = parse_answer(first)
        if self.config.rounds == 2:
            second = parse_answer(texts[1])
            # Round 2 has no perception: unlabelled leading text there is the action itself.
            lead = second.pop("perception", "")
            second["final_action"] = second["final_action"] or lead
            parts.update({k: v for k, v in second.items() if v})
        action, valid = parse_action(parts.get("final_action") or texts[-1])
        return Decision(action=action, text="\n".join(texts), parts=parts, invalid=not valid,
                        prompt="\n".join(prompts), image=image)
