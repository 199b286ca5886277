"""Shared leaf of every package: planar geometry and frames, robot limits, file I/O, the worker
pool and command-line value checks.

It depends on numpy and the standard library only and imports no other package of the project,
so the labeler can use it without depending on the simulator (docs/ARCHITECTURE.md).
"""
