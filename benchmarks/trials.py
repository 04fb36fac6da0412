"""What a trial is: its spec, the problem it plans on, its seed and budget, and the plugins it loads.

Everything here is shared by the supervisor and the trial process; nothing here starts a process.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from ditree_envs.maze import builtin_map_path
from ditree_envs.problem import PlanningProblem
from ditree_envs.robots import find_robot, robot_names
from ditree_envs.scenarios import Scenario


class _RegistryEnvs(Mapping):
    """robot name -> its env class as ``"module:Class"``, read from the robot registry
    (:mod:`ditree_envs.robots`) on every access, so robots registered later are included."""

    def __getitem__(self, robot: str) -> str:
        spec = find_robot(robot)
        if spec is None:
            raise KeyError(robot)
        return spec.env_entry_point

    def __iter__(self) -> Iterator[str]:
        return iter(robot_names())

    def __len__(self) -> int:
        return len(robot_names())


#: Gymnasium env class per robot ("module:Class"); imported only when that robot is used.
ROBOT_ENVS: Mapping[str, str] = _RegistryEnvs()
#: How long building the problem and the planner may take before a trial counts as hung [s].
SETUP_TIMEOUT_S = 300.0
#: The largest budget and grace [s] (about 11.6 days): a trial's backstop is a ``signal.alarm``
#: of budget + grace + 10 whole seconds, which must stay below 2**31.
MAX_SECONDS = 1_000_000


# --- problems, seeds, budgets -----------------------------------------------------------------
def env_class(robot: str):
    """The Gymnasium env class of a robot, imported lazily (the ant needs MuJoCo)."""
    spec = find_robot(robot)
    if spec is None:
        raise ValueError(f"unknown robot {robot!r}; choose from {', '.join(robot_names())}")
    return spec.env_class()


def make_problem(robot: str, scenario: Scenario, seed: int | None = None) -> PlanningProblem:
    """The planning problem of ``scenario`` for ``robot``, as the robot's env hands it out.

    Built-in scenarios go through the env's ``scenario=`` argument; a user's own scenario (from
    a scenario file) through its map path and cells. The env is reset with ``seed`` so that a
    robot whose reset is random (the ant's start noise) gives every planner the same problem.
    """
    cls = env_class(robot)
    if scenario.split in ("test", "validation") and scenario.map_path is None:
        env = cls(scenario=scenario.name)
    else:
        env = cls(maze_map=scenario.map_path or builtin_map_path(scenario.map_name),
                  start_cell=scenario.start_cell, start_heading_deg=scenario.start_heading_deg,
                  goal_cell=scenario.goal_cell)
    try:
        env.reset(seed=seed)
        problem = env.unwrapped.planning_problem()
    finally:
        env.close()
    problem.name = scenario.name
    return problem


def trial_seed(scenario: str, trial: int) -> int:
    """The seed of a trial: a stable hash of (scenario, trial), the same for every planner."""
    return zlib.crc32(f"{scenario}#{trial}".encode()) & 0x7FFFFFFF


def interleaved(robot: str, variants: Mapping[str, tuple[str, dict]], scenarios, seeds: int,
                first_seed: int = 0):
    """Planner variants interleaved trial by trial, for tuning tools that plan in one process:
    yields ``(label, planner, scenario, k, seed, problem)`` for every scenario, seed index ``k``
    (``first_seed`` to ``first_seed + seeds - 1``: two processes can split the seeds) and
    variant, the planner prepared on its problem (one thread; every variant plans the same
    queries with the same seeds)."""
    import torch

    from planners.base import make_planner, prepare_planner

    torch.set_num_threads(1)
    planners = {label: make_planner(name, **params) for label, (name, params) in variants.items()}
    for sc in scenarios:
        for k in range(first_seed, first_seed + seeds):
            seed = trial_seed(sc.name, k)
            for label, planner in planners.items():
                problem = make_problem(robot, sc, seed=seed)
                prepare_planner(planner, problem)
                yield label, planner, sc, k, seed, problem


def kill_grace(budget_s: float) -> float:
    """Time past the budget before a trial is hard-killed: max(5 s, 10 % of the budget)."""
    return max(5.0, 0.1 * float(budget_s))


@dataclass(frozen=True)
class TrialSpec:
    """Everything a trial process needs (picklable; sent to the process or the Ray task)."""

    robot: str
    planner: str
    scenario: Scenario | None
    trial: int
    seed: int
    budget_s: float
    grace_s: float
    params: dict = field(default_factory=dict)
    plugins: tuple[str, ...] = ()
    plot: bool = False
    setup_timeout_s: float = SETUP_TIMEOUT_S

    @property
    def key(self) -> tuple[str, str, str, int]:
        return (self.robot, self.planner, self.scenario.name if self.scenario else "", self.trial)

    @property
    def label(self) -> str:
        return f"{self.planner} on {self.scenario.name if self.scenario else '-'} trial {self.trial}"


def expand_trials(robot: str, planners: list[str], scenarios: list[Scenario], trials: int, budget_s: float,
                  *, params: dict[str, dict] | None = None, plugins: tuple[str, ...] = (),
                  plot: bool = False, grace_s: float | None = None) -> list[TrialSpec]:
    """planners x scenarios x trials, trial index outermost so a cut-short run stays balanced."""
    params = params or {}
    grace = kill_grace(budget_s) if grace_s is None else float(grace_s)
    return [TrialSpec(robot, p, sc, t, trial_seed(sc.name, t), float(budget_s), grace,
                      dict(params.get(p, {})), tuple(plugins), plot)
            for t in range(trials) for sc in scenarios for p in planners]


# --- plugins ----------------------------------------------------------------------------------
def load_plugins(plugins) -> list[str]:
    """Import each plugin: a module path (``mypkg.planners``) or a ``.py`` file path.

    A plugin registers its planners with :func:`planners.register_planner` when imported.
    """
    loaded = []
    for plugin in plugins:
        if plugin.endswith(".py") or os.sep in plugin:
            path = Path(plugin).resolve()
            if not path.is_file():
                raise ImportError(f"plugin file not found: {plugin}")
            name = "ditree_plugin_" + re.sub(r"\W", "_", path.stem) + f"_{zlib.crc32(str(path).encode()):x}"
            if name not in sys.modules:
                spec = importlib.util.spec_from_file_location(name, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[name] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[name]
                    raise
            loaded.append(name)
        else:
            importlib.import_module(plugin)
            loaded.append(plugin)
    return loaded

