"""Closed-loop evaluation and scoring.

- ``eval.runner``: run policies over scenes x seeds (``autospatial-sim evaluate``);
- ``eval.metrics`` / ``eval.aggregate``: SPEC section 6 metrics per episode, mean and 95% interval;
- ``eval.trajectory`` / ``eval.results``: the files of an evaluation folder;
- ``eval.spatial``: the spatial benchmark's keyword score (``autospatial-sim bench-spatial``);
- ``eval.report``: report.md and plots;
- ``eval.recorder`` / ``eval.replay``: Rerun recordings.
"""
