"""Imported once by the trial fork server: warms the compiled kernels every trial uses.

The car's dynamics and collision tests are numba functions whose first call in a process loads
their cached machine code and numba's own modules (about 1 s here). Doing that once in the fork
server means every forked trial process starts with them loaded. A failure here only costs speed.
"""

from __future__ import annotations


def warm() -> None:
    try:
        import numpy as np

        from ditree_envs.scenarios import get_scenario

        from .runner import make_problem
        problem = make_problem("car", get_scenario("Corridor"), seed=0)
        states = problem.propagate(problem.start[None], np.zeros((1, 2, problem.action_dim)))[0]
        problem.is_valid(states)
        problem.clearance(states)
        problem.goal_reached(states)
        problem.local_map(states[:1])
    except Exception:  # noqa: BLE001  (never break the fork server over a warm-up)
        pass


warm()
