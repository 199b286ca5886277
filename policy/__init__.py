"""Policies for AutoSpatial-Sim: the VLM policy, the tiny offline model, training and baselines.

``make_policy("oracle" | "straight" | "sfm" | "vlm:MODEL_DIR", **kw)`` builds any of them; the
VLM (and torch) is imported only when a ``vlm:`` spec asks for it.
"""
from __future__ import annotations

import dataclasses
from typing import Any

from policy.actions import ALL_ACTIONS, HEADINGS, SPEEDS, STOP, Action, parse_action
from policy.base import Decision, Policy, PolicyOutput
from policy.controller import ActionController, RobotLimits

POLICY_SPECS = ("oracle", "straight", "sfm", "vlm:MODEL_DIR")


def make_policy(spec: str, **kwargs: Any) -> Policy:
    """Build a policy from its spec: "oracle", "straight", "sfm" or "vlm:MODEL_DIR"."""
    name, _, arg = spec.partition(":")
    name = name.strip().lower()
    if name == "vlm":
        if not arg:
            raise ValueError(f"policy spec {spec!r}: 'vlm' needs a model folder, e.g. 'vlm:models/tiny'")
        from policy.vlm import VLMConfig, VLMPolicy

        limits = kwargs.pop("limits", None)
        unknown = set(kwargs) - {f.name for f in dataclasses.fields(VLMConfig)}
        if unknown:
            raise ValueError(f"policy spec {spec!r}: unknown option(s) {sorted(unknown)} (fields of policy.vlm.VLMConfig)")
        return VLMPolicy(arg, VLMConfig(**kwargs), limits=limits)
    if arg:
        raise ValueError(f"policy spec {spec!r}: only 'vlm' takes an argument")
    from policy import baselines

    factories = {"oracle": baselines.OraclePolicy, "straight": baselines.StraightPolicy,
                 "sfm": baselines.SocialForcePolicy}
    if name not in factories:
        raise ValueError(f"unknown policy {spec!r}; expected one of {', '.join(POLICY_SPECS)}")
    return factories[name](**kwargs)


__all__ = ["ALL_ACTIONS", "HEADINGS", "SPEEDS", "STOP", "Action", "ActionController", "Decision", "Policy",
           "PolicyOutput", "POLICY_SPECS", "RobotLimits", "make_policy", "parse_action"]
