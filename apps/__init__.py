"""The application layer: what wires the packages together, above all of them.

    apps/       cli (the `autospatial-sim` program), generate, demo, dagger
      |  imports
      v
    eval/       closed-loop runs, metrics, reports, replays
    policy/     images + text -> actions: VLM, baselines, training
    labeler/    frames -> spatial VQA (pure)
    autospatial_sim/  scenes, world, renderer, env, the one rollout loop
    autospatial_common/  geometry, frames, limits, file I/O, worker pool (numpy only)

No package below imports `apps` (docs/ARCHITECTURE.md).
"""
