"""A second name for DiTree, ``ditree-b``, so that two checkpoints (or two settings) run
interleaved in one benchmark, trial by trial on the same seeds, and machine load hits both alike.

    ditree-bench run --plugin benchmarks.ditree_alias --planners ditree,ditree-b \\
        --param ditree.checkpoint=flow --param ditree-b.checkpoint=runs/car_generated/best.pt

``ditree-b`` is the same planner class with the same per-robot defaults (they are looked up
under ``ditree``); only the name in the results differs.
"""

from __future__ import annotations

from planners.base import register_planner


def _ditree(**params):
    from planners.ditree import DiTree

    return DiTree(**params)


register_planner("ditree-b", _ditree)
