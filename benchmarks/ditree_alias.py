"""More names for DiTree, ``ditree-b``, ``ditree-c`` and ``ditree-d``, so that two to four
checkpoints (or settings) run interleaved in one benchmark, trial by trial on the same seeds, and
machine load hits them alike.

    ditree-bench run --plugin benchmarks.ditree_alias --planners ditree,ditree-b \\
        --param ditree.checkpoint=flow --param ditree-b.checkpoint=runs/car_generated/best.pt

``ditree-bench track`` re-plans such trials too (it imports the plugins a run recorded).
The aliases are the same planner class with the same per-robot defaults (they are looked up
under ``ditree``); only the name in the results differs.
"""

from __future__ import annotations

from planners.base import register_planner


def _ditree(**params):
    from planners.ditree import DiTree

    return DiTree(**params)


for _name in ("ditree-b", "ditree-c", "ditree-d"):
    register_planner(_name, _ditree)
