"""More names for the built-in planners, ``<planner>-b``, ``-c`` and ``-d`` (``ditree-b``,
``ditree-sst-b``, ``sst-c``, ...), so that two to four checkpoints or settings of one planner run
interleaved in one benchmark, trial by trial on the same seeds, and machine load hits them alike
(an ablation, or a checkpoint against another):

    ditree-bench run --plugin benchmarks.ditree_alias --planners ditree,ditree-b \\
        --param ditree.checkpoint=flow --param ditree-b.checkpoint=runs/car_generated/best.pt
    ditree-bench run --plugin benchmarks.ditree_alias --planners ditree-sst,ditree-sst-b \\
        --param ditree-sst-b.shortcut=false          # what the shortcut pass adds

``ditree-bench track`` re-plans such trials too (it imports the plugins a run recorded).
An alias is the same planner class with the same per-robot defaults (each planner looks them up
under its own name); only the name in the results differs.
"""

from __future__ import annotations

from planners.base import register_planner
from planners.builtin import BUILTIN, _lazy

#: The suffixes of the aliases each built-in planner gets.
SUFFIXES = ("b", "c", "d")

for _planner, (_module, _cls) in BUILTIN.items():
    for _suffix in SUFFIXES:
        register_planner(f"{_planner}-{_suffix}", _lazy(_module, _cls))
