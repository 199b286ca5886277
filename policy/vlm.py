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

from collections.abc import Mapping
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


class VLMPolicy(Policy):
    """Drives the robot with a local image-text-to-text model (see the module docstring).

    ``with_goal``: state the goal in the round-2 question as the simulated records do (the
    default, for every model); ``False`` asks the question of records without a goal (CODa,
    manual annotations), e.g. for vanilla experiments. ``rounds=1`` asks one question for all
    five parts (for vanilla models).
    """

    name = "vlm"

    def __init__(self, model_dir: str | Path, decision_period: int = 5, limits: Any = None, *,
                 max_new_tokens: int = 384, rounds: int = 2, with_goal: bool = True,
                 device: str | None = None, dtype: str | None = None, do_sample: bool = False,
                 temperature: float = 1.0, min_visible: float = 0.3, max_marked: int = len(PALETTE)) -> None:
        super().__init__(decision_period=decision_period, limits=limits)
        from policy.generation import load_model
        from policy.tiny import read_marker

        if rounds not in (1, 2):
            raise ValueError(f"rounds must be 1 or 2, got {rounds}")
        self.model_dir = Path(model_dir)
        self.loaded = load_model(self.model_dir, device=device, dtype=dtype)
        self.model_name = self.loaded.name
        self.rounds = rounds
        marker = read_marker(self.model_dir)
        self.with_goal = bool(with_goal)
        self.image_size = marker.get("image_size")  # boxes are drawn at the training images' size
        self.max_new_tokens = int(max_new_tokens)
        self.do_sample, self.temperature = do_sample, temperature
        self.min_visible, self.max_marked = min_visible, max_marked
        self.system = system_prompt() if self.loaded.system_prompt else None

    def _ask(self, messages: list[dict[str, Any]], image: np.ndarray) -> str:
        from policy.generation import generate_batch

        return generate_batch(self.loaded, [messages], [image], max_new_tokens=self.max_new_tokens,
                              do_sample=self.do_sample, temperature=self.temperature)[0]

    def decide(self, observation: Mapping[str, Any], info: Mapping[str, Any]) -> Decision:
        image, pedestrians = at_size(np.asarray(observation["image"], dtype=np.uint8),
                                     info.get("pedestrians", []), self.image_size)
        marked = select_marked(pedestrians, self.min_visible, self.max_marked)
        image = draw_marks(image, marked)
        colours = [colour for _, colour in marked]
        question = vqa.round1_question(colours, template=0, image=False)
        goal = frame_goal(observation, info) if self.with_goal else None
        # Exactly the question of a dataset record of this frame (template ROUND2_TEMPLATE).
        follow_up = vqa.round2_question(goal=goal, template=ROUND2_TEMPLATE)
        if self.rounds == 1:
            where = vqa.goal_sentence(goal) if goal is not None else ""
            question = f"{question} {where} Then choose the robot's final action and explain it.".replace("  ", " ")
        messages = ([{"role": "system", "content": self.system}] if self.system else []) + [
            user_message(question, image=True)]
        first = self._ask(messages, image)
        texts, prompts = [first], [question]
        if self.rounds == 2:
            messages += [{"role": "assistant", "content": first}, user_message(follow_up, image=False)]
            texts.append(self._ask(messages, image))
            prompts.append(follow_up)
        parts = parse_answer(first)
        if self.rounds == 2:
            second = parse_answer(texts[1])
            # Round 2 has no perception: unlabelled leading text there is the action itself.
            lead = second.pop("perception", "")
            second["final_action"] = second["final_action"] or lead
            parts.update({k: v for k, v in second.items() if v})
        action, valid = parse_action(parts.get("final_action") or texts[-1])
        return Decision(action=action, text="\n".join(texts), parts=parts, invalid=not valid,
                        prompt="\n".join(prompts), image=image)
