"""Planners behind one protocol: RRT and SST baselines, DP and DiTree.

``make_planner("rrt")`` builds one by name; ``planner_names()`` lists what is registered.
"""

from .base import (
                   Deadline,
                   Planner,
                   PlanResult,
                   make_planner,
                   param,
                   params_dict,
                   planner_names,
                   register_planner,
)

__all__ = ["Deadline", "PlanResult", "Planner", "make_planner", "param", "params_dict",
           "planner_names", "register_planner"]
