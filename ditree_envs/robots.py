"""The robot registry: the one place where planners, the harness, the dataset CLI and training
learn about a robot.

A robot is a :class:`RobotSpec`: its name, where its model and its envs live (as ``"module:attr"``
strings, imported on first use, so that asking about the ant does not load MuJoCo), the env ids it
registers, what its learned policy sees (:attr:`RobotSpec.features`), its footprint, the scalar
step OMPL calls per state, each planner's defaults for it, the checkpoint shipped for it and how
``ditree-dataset`` makes expert data for it. :func:`register_robot` adds one (its Gymnasium ids
included); :func:`get_robot` looks one up, and an unknown name lists the registered ones.

The built-in robots (car, ant, point) are entries of :data:`BUILTIN`: the module that defines each one's
spec, imported the first time the registry is asked for robots. A planner only ever sees
``get_robot(problem.robot.name)``, never ``ditree_envs.car`` or ``ditree_envs.ant``, so a robot of
your own needs no planner edit (docs/robots.md, "The robot registry").
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

#: name -> module whose import registers the built-in robot (MuJoCo-free: specs are data)
BUILTIN = {"car": "ditree_envs.car.spec", "ant": "ditree_envs.ant.spec",
           "point": "ditree_envs.point.spec"}

_REGISTRY: dict[str, RobotSpec] = {}


class UnknownRobotError(KeyError, ValueError):
    """A robot name that is not registered; the message lists the registered ones. A KeyError (a
    failed look-up) and a ValueError (a bad argument), so either ``except`` catches it."""

    def __str__(self) -> str:  # KeyError quotes its message; this one reads as a sentence
        return str(self.args[0]) if self.args else ""


def resolve(ref: str | Callable | Any) -> Any:
    """``"package.module:attr"`` imported, anything else returned as it is."""
    if not isinstance(ref, str):
        return ref
    module, sep, attr = ref.partition(":")
    if not sep:
        raise ValueError(f"expected 'module:attr', got {ref!r}")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class ExpertSpec:
    """How ``ditree-dataset <robot>`` makes expert episodes.

    Attributes:
        help: the subcommand's help line.
        run: ``run(args: argparse.Namespace) -> exit status`` (``"module:function"``).
        max_steps: default steps per episode.
        add_arguments: optional ``add_arguments(parser)`` for the robot's own flags.
    """

    help: str
    run: str | Callable
    max_steps: int
    add_arguments: str | Callable | None = None


@dataclass(frozen=True)
class RobotSpec:
    """Everything the rest of ditree needs to know about one robot.

    Attributes:
        name: the robot's name (``--robot NAME``, ``PlanningProblem.robot.name``).
        robot: the robot model (:class:`~ditree_envs.problem.Robot`) as ``"module:attr"`` (or a
            zero-argument callable returning it); built on first use by :meth:`make_robot`.
        env_prefix: the Gymnasium id prefix: ids are ``<prefix>-<Scenario>-v0``, ``<prefix>-Train-v0``
            (the training maze), ``<prefix>-v0`` (any map) and ``<prefix>-Procedural-v0``.
        env_entry_point: the env class for a scenario or map (``"module:Class"``).
        procedural_entry_point: the env class that draws a new generated map per reset (or None).
        max_episode_steps: the ids' time limit in steps.
        scenarios: the built-in scenario names that get an id each.
        train_map: the map of ``<prefix>-Train-v0`` (None: no such id).
        scenario_tables: whose built-in scenario tables (``assets/scenarios/<split>_scenarios_<name>.csv``)
            the robot's scenarios come from; None: its own name. A robot on the car's 1 m cells
            can plan on the car's tables (the point does).
        extra: the pip extra with the robot's optional dependencies (for error messages).
        features: what the learned policy sees: the fields of
            :class:`planners.learning.features.RobotFeatures` (``obs`` a ``"module:function"``
            ``states[..., n] -> [..., obs_dim]``); empty: no learned policy for this robot.
        footprint: collision discs ``(forward offset [m], radius [m])`` in the robot frame.
        scalar_hooks: ``"module:function"`` ``hooks(robot, maze) -> (step, collides, angle_dims)``
            with ``step(state: list, action: list) -> state`` one env step and ``collides(state:
            list) -> bool``, for per-state callbacks (OMPL); None: batched calls with B = 1.
        planner_defaults: per planner name, the values of its tunables left unset.
        checkpoint: the policy file shipped in ``planners/checkpoints/`` (None: none ships).
        student_checkpoint: a one-step student distilled from ``checkpoint``
            (:mod:`planners.learning.distill`), shipped beside it and planned with by default
            while it is the student of the shipped ``checkpoint`` (None: none ships).
        named_checkpoints: other policy files shipped beside them, by the name a planner's
            ``checkpoint`` may give instead of a path (the car: its one-maze policies,
            ``flow-onemaze`` and ``student-onemaze``, kept after the generated-maps ones became
            the default).
        dataset_id: the default expert dataset ``ditree-train`` fits.
        expert: how ``ditree-dataset`` makes expert data (None: no subcommand).
    """

    name: str
    robot: str | Callable[[], Any]
    env_prefix: str
    env_entry_point: str
    procedural_entry_point: str | None = None
    max_episode_steps: int = 1000
    scenarios: tuple[str, ...] = ()
    train_map: str | None = None
    scenario_tables: str | None = None
    extra: str | None = None
    features: dict[str, Any] = field(default_factory=dict)
    footprint: tuple[tuple[float, float], ...] = ()
    scalar_hooks: str | Callable | None = None
    planner_defaults: dict[str, dict[str, Any]] = field(default_factory=dict)
    checkpoint: str | None = None
    student_checkpoint: str | None = None
    named_checkpoints: dict[str, str] = field(default_factory=dict)
    dataset_id: str | None = None
    expert: ExpertSpec | None = None

    @cached_property
    def model(self) -> Any:
        """The robot model, imported (and built) on first use."""
        ref = self.robot
        obj = resolve(ref)
        return obj() if not isinstance(ref, str) and callable(obj) else obj

    def make_robot(self) -> Any:
        """The robot model (the same object on every call)."""
        return self.model

    def env_id(self, scenario: str) -> str:
        """The Gymnasium id of a built-in scenario (``"Race"`` -> ``"CarMaze-Race-v0"``)."""
        return f"{self.env_prefix}-{scenario}-v0"

    def env_ids(self) -> list[str]:
        """Every id this robot registers: per scenario, the training maze, any map, procedural."""
        ids = [self.env_id(n) for n in self.scenarios]
        if self.train_map is not None:
            ids.append(self.env_id("Train"))
        ids.append(f"{self.env_prefix}-v0")
        if self.procedural_entry_point is not None:
            ids.append(self.env_id("Procedural"))
        return ids

    def env_class(self) -> type:
        """The env class, imported now; an ImportError names the pip extra that brings it."""
        try:
            return resolve(self.env_entry_point)
        except ImportError as exc:
            hint = f" (pip install 'ditree[{self.extra}]')" if self.extra else ""
            raise ImportError(f"the {self.name} robot needs {self.env_entry_point.split(':')[0]}, "
                              f"which failed to import: {exc}{hint}") from exc

    def defaults_for(self, planner: str) -> dict[str, Any]:
        """The robot's values for ``planner``'s unset tunables (empty if it has none)."""
        return dict(self.planner_defaults.get(planner, {}))

    def register_envs(self) -> None:
        """Register this robot's Gymnasium ids (ids already registered are left alone)."""
        import gymnasium as gym

        def reg(env_id: str, entry: str, **kwargs: Any) -> None:
            if env_id not in gym.registry:
                gym.register(id=env_id, entry_point=entry, max_episode_steps=self.max_episode_steps,
                             kwargs=kwargs)

        for name in self.scenarios:
            reg(self.env_id(name), self.env_entry_point, scenario=name)
        if self.train_map is not None:
            reg(self.env_id("Train"), self.env_entry_point, maze_map=self.train_map)
        reg(f"{self.env_prefix}-v0", self.env_entry_point)
        if self.procedural_entry_point is not None:
            reg(self.env_id("Procedural"), self.procedural_entry_point)


def register_robot(spec: RobotSpec, envs: bool = True) -> RobotSpec:
    """Add ``spec`` to the registry (replacing a robot of the same name) and, with ``envs``,
    register its Gymnasium ids. Returns the spec."""
    if not spec.name or not isinstance(spec.name, str):
        raise ValueError(f"a robot needs a non-empty name, got {spec.name!r}")
    _REGISTRY[spec.name] = spec
    if envs:
        spec.register_envs()
    return spec


def _load_builtin() -> None:
    for name, module in BUILTIN.items():
        if name not in _REGISTRY:
            importlib.import_module(module)


def robot_names() -> list[str]:
    """The registered robots' names, built-ins first."""
    _load_builtin()
    return list(_REGISTRY)


def get_robot(name: str) -> RobotSpec:
    """The spec of robot ``name``; :class:`UnknownRobotError` (a KeyError) lists the registered ones."""
    if name not in _REGISTRY and name in BUILTIN:
        importlib.import_module(BUILTIN[name])
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownRobotError(f"unknown robot {name!r}; registered robots: "
                                f"{', '.join(robot_names())}") from None


def find_robot(name: str) -> RobotSpec | None:
    """The spec of robot ``name``, or None where it is not registered (a hand-built robot)."""
    try:
        return get_robot(name)
    except UnknownRobotError:
        return None
