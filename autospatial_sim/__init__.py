"""AutoSpatial-Sim: a Gymnasium testbed for VLM social robot navigation.

`import autospatial_sim` registers `AutoSpatial/SocialNav-v0`.
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"
ENV_ID = "AutoSpatial/SocialNav-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="autospatial_sim.env:SocialNavEnv")


def make_env(scene: str = "crossing", seed: int | None = None, **overrides):
    """The environment without gym wrappers (drivers that step it themselves), reset when `seed` is given."""
    from .env import SocialNavEnv

    env = SocialNavEnv(scene, **overrides)
    if seed is not None:
        env.reset(seed=seed)
    return env


def __getattr__(name):  # lazy, so `import autospatial_sim` stays light
    if name in ("SocialNavEnv",):
        from .env import SocialNavEnv
        return SocialNavEnv
    if name in ("load_scene", "available_scenes", "SceneError"):
        from . import scene
        return getattr(scene, name)
    raise AttributeError(name)
