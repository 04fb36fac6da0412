"""The Planner protocol, the result every planner returns, and the planner registry.

Every planner implements ``plan(problem, budget_s, seed) -> PlanResult``. Its tunables are a
dataclass of :class:`Param` fields (a default and a one-line note on the trade-off), declared in
one place and stored with every result. Register a planner with :func:`register_planner` so that
``ditree-bench --planners NAME`` finds it; the harness needs no edit.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ditree_envs.problem import PlanningProblem
from ditree_envs.robots import find_robot, get_robot

PHASES = ("sampling", "propagation", "collision", "nearest_neighbour")


def param(default: Any, note: str) -> Any:
    """A planner tunable: its default and a one-line note on what it trades off."""
    return field(default=default, metadata={"note": note})


def params_dict(cfg: Any) -> dict[str, Any]:
    """A planner config dataclass as a plain dict (stored with every result)."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}


#: The robot whose planner defaults a robot without its own takes (a hand-built robot that is
#: not registered, or a registered one with no entry for that planner).
FALLBACK_ROBOT = "car"


def robot_defaults(planner: str, robot: str) -> dict[str, Any]:
    """The values that robot ``robot`` gives ``planner``'s unset tunables, from the robot registry
    (:attr:`ditree_envs.robots.RobotSpec.planner_defaults`); a robot without an entry for the
    planner takes :data:`FALLBACK_ROBOT`'s."""
    spec = find_robot(robot)
    if spec is not None and planner in spec.planner_defaults:
        return spec.defaults_for(planner)
    return get_robot(FALLBACK_ROBOT).defaults_for(planner)


def resolve_robot_defaults(cfg: Any, planner: str, robot: str) -> Any:
    """``cfg`` with every field still at its declared default (None, or 0 for a count of steps)
    that has a default for ``robot`` (:func:`robot_defaults` of ``planner``) replaced by it: one
    planner, settings per robot. A value a user sets that differs from the declared default is
    never overridden, so a per-robot field declares a default that means "unset" (None, or 0
    where 0 is not a usable value)."""
    own = robot_defaults(planner, robot)
    declared = {f.name: f.default for f in dataclasses.fields(cfg)}
    return dataclasses.replace(cfg, **{k: v for k, v in own.items()
                                       if _same(getattr(cfg, k), declared[k])})


def _same(value: Any, default: Any) -> bool:
    return value is default or (type(value) is type(default) and value == default)


def params_doc(cls: type) -> list[tuple[str, Any, str]]:
    """(name, default, note) for each tunable of a config dataclass."""
    return [(f.name, f.default, f.metadata.get("note", "")) for f in dataclasses.fields(cls)]


@dataclass
class PlanResult:
    """What every planner returns.

    Attributes:
        success: a path reaching the goal region was found within the budget.
        states: ``[T+1, n]`` the state path at the env's dt (row 0 is the start); empty on failure.
        actions: ``[T, m]`` the actions that produce ``states`` from the start, one per env step.
        time_to_solution_s: wall time from the call to the first solution (``nan`` on failure).
        iterations: planner iterations (tree expansions, rollouts, ...).
        tree_size: nodes in the search tree at the end (0 for tree-less planners).
        time_split: seconds spent per phase (:data:`PHASES`), where the planner measures it.
        params: the tunables the planner ran with.
        implementation: which implementation ran (e.g. ``"ompl-2.0.1 oc.RRT"``).
        tree: optional ``[E, 2, 2]`` planar tree edges (parent xy, child xy) for plots.
        extra: anything else worth keeping (goal hits, restarts, ...).
        path_length_m: planar length of the robot's path along ``states`` (nan on failure).
        path_duration_s: ``len(actions)`` steps times the env's dt (nan on failure).
        cost_history: an anytime planner's improvements, ``[[t_s, cost], ...]`` in the order
            found: ``t_s`` seconds after the call (the first entry is the first solution, at
            ``time_to_solution_s``), ``cost`` the planner's objective for the best path so far,
            in the unit ``cost_metric`` names; empty for planners that stop at a first solution.
        cost_metric: what ``cost_history`` measures: ``"duration_s"`` (path duration) or
            ``"length_m"`` (planar path length); empty when there is no history.
    """

    success: bool
    states: np.ndarray
    actions: np.ndarray
    time_to_solution_s: float = float("nan")
    iterations: int = 0
    tree_size: int = 0
    time_split: dict[str, float] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    implementation: str = ""
    tree: np.ndarray | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    path_length_m: float = float("nan")
    path_duration_s: float = float("nan")
    cost_history: list[list[float]] = field(default_factory=list)
    cost_metric: str = ""

    @classmethod
    def failure(cls, problem: PlanningProblem, **kw) -> PlanResult:
        return cls(False, np.zeros((0, problem.state_dim)), np.zeros((0, problem.action_dim)), **kw)

    @classmethod
    def solved(cls, problem: PlanningProblem, states: np.ndarray, actions: np.ndarray,
               time_to_solution_s: float, **kw) -> PlanResult:
        """A success, with its path length and duration measured on ``problem``."""
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        return cls(True, states, actions, time_to_solution_s=time_to_solution_s,
                   path_length_m=problem.path_length(states), path_duration_s=len(actions) * problem.dt,
                   **kw)


@runtime_checkable
class Planner(Protocol):
    """A motion planner: finds actions that take ``problem.start`` into the goal region.

    A planner with a one-off set-up that does not depend on the query (loading a policy network)
    may also define ``prepare(problem) -> None``. It is optional: the harness calls it, where it
    exists, before the planning clock and the kill clock start, and records its time as set-up;
    ``plan`` must do the same set-up itself when ``prepare`` was not called. It may define
    ``check_robot(robot_name) -> None`` too, raising ValueError for settings that cannot plan for
    that robot (:func:`check_planner`).
    """

    name: str

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        """Plan for at most ``budget_s`` seconds of wall time, reproducibly for a given seed."""


#: The objectives an anytime planner's ``cost_history`` may measure (:attr:`PlanResult.cost_metric`).
COST_METRICS = ("duration_s", "length_m")


def check_planner(planner: Any, robot: str) -> None:
    """Raise ValueError, naming the setting, if ``planner``'s settings cannot plan for ``robot``
    (a registry name); the harness calls it once per planner before any trial, so a bad
    combination is one clear error instead of a crashed row per trial. It checks what every
    planner's config may hold (a ``headroom`` needs the robot's ``actuator_limits``), then the
    planner's own ``check_robot(robot)`` where it has one."""
    from ditree_envs.problem import check_headroom

    headroom = getattr(getattr(planner, "cfg", None), "headroom", 0.0) or 0.0
    if headroom > 0:  # the problem's own check, before there is a problem
        check_headroom(get_robot(robot).make_robot(), headroom)
    hook = getattr(planner, "check_robot", None)
    if hook is not None:
        hook(robot)


def prepare_planner(planner: Any, problem: PlanningProblem) -> float:
    """Run ``planner.prepare(problem)`` if it has one; returns the seconds it took (0 if none)."""
    prepare = getattr(planner, "prepare", None)
    if prepare is None:
        return 0.0
    t0 = time.perf_counter()
    prepare(problem)
    return time.perf_counter() - t0


class Deadline:
    """A wall-clock budget, checked inside long operations (a termination condition)."""

    def __init__(self, budget_s: float):
        if not budget_s > 0:
            raise ValueError(f"budget must be > 0 seconds, got {budget_s}")
        self.start = time.perf_counter()
        self.end = self.start + float(budget_s)

    def expired(self) -> bool:
        return time.perf_counter() >= self.end

    def elapsed(self) -> float:
        return time.perf_counter() - self.start


class PhaseTimer:
    """Accumulates wall time per phase: ``with timer("collision"): ...``."""

    def __init__(self) -> None:
        self.totals = {p: 0.0 for p in PHASES}
        self._phase = ""
        self._t0 = 0.0

    def __call__(self, phase: str) -> PhaseTimer:
        self._phase = phase
        return self

    def __enter__(self) -> PhaseTimer:
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self.totals[self._phase] = self.totals.get(self._phase, 0.0) + time.perf_counter() - self._t0


# --- registry -------------------------------------------------------------------------------
_REGISTRY: dict[str, Callable[..., Planner]] = {}


def register_planner(name: str, factory: Callable[..., Planner]) -> None:
    """Make ``factory(**params) -> Planner`` available under ``name`` (overrides an earlier one)."""
    _REGISTRY[name] = factory


def planner_names() -> list[str]:
    from . import builtin  # noqa: F401  (registers the built-in planners)
    return list(_REGISTRY)


def make_planner(name: str, **params: Any) -> Planner:
    """Build a registered planner by name; unknown names raise a KeyError listing the known ones."""
    names = planner_names()
    if name not in _REGISTRY:
        raise KeyError(f"unknown planner {name!r}; known planners: {', '.join(names)}")
    return _REGISTRY[name](**params)
