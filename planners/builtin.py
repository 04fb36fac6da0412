"""Registers the planners that ship with ditree. Imported lazily by the registry.

Each entry imports its module only when the planner is built, so that e.g. OMPL or torch are
needed only by the planners that use them.
"""

from __future__ import annotations

from .base import register_planner


def _lazy(module: str, cls: str):
    def factory(**params):
        import importlib
        return getattr(importlib.import_module(module, __package__), cls)(**params)
    return factory


# name -> (module, class); the planner issues fill this table in
BUILTIN = {
    "rrt": (".ompl_rrt", "OMPLRRT"),
    "sst": (".sst", "SST"),
    "rrt-uniform": (".rrt_uniform", "UniformRRT"),
    "dp": (".dp", "DP"),
    "ditree": (".ditree", "DiTree"),
    "ditree-sst": (".ditree_sst", "DiTreeSST"),
}

for _name, (_mod, _cls) in BUILTIN.items():
    register_planner(_name, _lazy(_mod, _cls))
