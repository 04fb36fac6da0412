"""OMPL's kinodynamic RRT (``ompl.control.RRT``) on a :class:`PlanningProblem`.

OMPL runs the search in C++ and calls back into Python for every 0.02 s propagation step (the
robot's own scalar dynamics step) and for every state's validity (the robot's own exact collision
test, returning a Python ``bool``: OMPL 2.0.1 fails on ``numpy.bool_``). One RRT iteration samples a
state (the goal region with probability ``goal_bias``), takes the nearest tree node in OMPL's state
metric, draws one uniformly random control and a duration of ``min_steps..max_steps`` steps, and
propagates while the states stay valid; the valid part is kept when it is at least ``min_steps``
long. OMPL tests the goal only at tree nodes (every step only with ``intermediate_states``).

The returned path is OMPL's control sequence expanded to one action per env step, re-simulated
from the start with ``problem.propagate`` and cut at its first state inside the goal; the
re-simulated path must be valid and end in the goal, or the run counts as a failure.

The robot provides scalar hooks (see :func:`scalar_hooks`); a robot without them is driven through
its batched ``propagate`` / ``in_collision`` with a batch of one, which works but is slower.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ditree_envs.problem import PlanningProblem
from ditree_envs.robots import find_robot, resolve

from .base import Deadline, PlanResult, param, params_dict, resolve_robot_defaults
from .checks import Ranges, check_params
from .tree import finish_path


@dataclass
class OMPLRRTConfig:
    """Tunables of the OMPL RRT baseline (chosen on the validation scenarios, docs/planners.md)."""

    min_steps: int = param(0, "shortest edge in env steps; OMPL drops valid prefixes shorter than "
                              "this (short = finer, more nodes; long = faster spread); 0: the "
                              "robot's default (car 8, ant 2)")
    max_steps: int = param(0, "longest edge in env steps (one random control held this long at "
                              "most); 0: the robot's default (car 64 = 1.28 s, the edge length "
                              "DiTree uses; ant 20 = 1 s)")
    goal_bias: float = param(0.05, "probability that the random sample is drawn in the goal "
                                   "region instead of the whole state space")
    state_space: str = param("realvector", "'realvector': R^n with the weights below applied as "
                                           "scales; 'compound': R^2 x SO2 x R^k with weighted "
                                           "sum-of-parts distance (wraps the heading)")
    heading_weight: float = param(0.25, "metric weight of the heading [per rad] relative to the "
                                        "position [per m] (a power of two keeps OMPL's states "
                                        "exact and fast; others cost an exact copy, 3x slower)")
    other_weight: float = param(0.25, "metric weight of the remaining state coordinates (speed, "
                                      "throttle, steering for the car); a power of two, as above")
    intermediate_states: bool = param(False, "add every propagation step as a tree node (goal "
                                             "tested at every step, 64x larger tree)")
    margin: float = param(0.0, "clearance [m] every planned state keeps from the walls beyond the "
                               "footprint (0 = may touch); slower per state (a clearance query)")
    headroom: float = param(0.0, "share of each actuator state's range (the car's throttle and "
                                 "steering angle) planned states leave unused at either end, for "
                                 "a tracker to correct with (0 = the full range)")

    #: Allowed ranges of the numeric tunables (inclusive).
    RANGES: ClassVar[Ranges] = {"goal_bias": (0.0, 1.0), "heading_weight": (0.0, None),
                                "other_weight": (0.0, None), "min_steps": (0, None),
                                "max_steps": (0, None), "margin": (0.0, None), "headroom": (0.0, 0.95)}

    def __post_init__(self) -> None:
        check_params(self, self.RANGES)
        if self.state_space not in ("realvector", "compound"):
            raise ValueError(f"state_space must be 'realvector' or 'compound', got {self.state_space!r}")


# --- the robot's scalar hooks ------------------------------------------------------------------
@dataclass
class ScalarHooks:
    """Per-state callables for OMPL callbacks.

    Attributes:
        step: ``step(state, action) -> next state`` for one env step (sequences of floats).
        collides: ``collides(state) -> bool`` the robot's exact collision test on the maze.
        angle_dims: indices of state coordinates that are angles (wrapped to [-pi, pi) in OMPL).
        implementation: how the hooks are computed (recorded with the result).
    """

    step: Callable[[list, list], tuple]
    collides: Callable[[list], bool]
    angle_dims: tuple[int, ...]
    implementation: str


def scalar_hooks(problem: PlanningProblem) -> ScalarHooks:
    """The robot's scalar step and collision test, or batched fallbacks (B = 1).

    A robot can provide ``scalar_hooks(maze) -> ScalarHooks`` itself, or name a function that
    builds them in its registry entry (:attr:`ditree_envs.robots.RobotSpec.scalar_hooks`; the
    car's wraps ``dynamics.step_scalar`` and ``CarRobot.collides_scalar``). On a problem with a
    margin (:meth:`~ditree_envs.problem.PlanningProblem.with_margin`) a state also collides when it
    is not more than the (effective) margin clear of the walls (the robot's batched ``clearance``,
    B = 1); with headroom (:meth:`~ditree_envs.problem.PlanningProblem.with_headroom`), when an
    actuator state is outside its range less the headroom.
    """
    hooks = _robot_hooks(problem)
    box = problem.actuator_box()
    if problem.effective_margin <= 0 and not box:
        return hooks
    robot, maze, n, margin = problem.robot, problem.maze, problem.state_dim, problem.effective_margin
    exact = hooks.collides

    def collides_tightened(s):
        if exact(s):
            return True
        if any(not lo <= s[i] <= hi for i, lo, hi in box):
            return True
        return margin > 0 and float(
            robot.clearance(maze, np.asarray(s, dtype=np.float64).reshape(1, n))[0]) <= margin

    tags = ("+margin" if margin > 0 else "") + ("+headroom" if box else "")
    return dataclasses.replace(hooks, collides=collides_tightened,
                               implementation=hooks.implementation + tags)


def _robot_hooks(problem: PlanningProblem) -> ScalarHooks:
    robot, maze = problem.robot, problem.maze
    own = getattr(robot, "scalar_hooks", None)
    if callable(own):
        return own(maze)
    spec = find_robot(robot.name)
    if spec is not None and spec.scalar_hooks is not None:
        step, collides, angle_dims = resolve(spec.scalar_hooks)(robot, maze)
        return ScalarHooks(step, collides, tuple(angle_dims), "python-scalar")

    n = problem.state_dim

    def batched_step(s, u):
        nxt = robot.propagate(np.asarray(s, dtype=np.float64).reshape(1, n),
                              np.asarray(u, dtype=np.float64).reshape(1, 1, -1))
        return nxt[0, 1].tolist()

    def batched_collides(s):
        return bool(robot.in_collision(maze, np.asarray(s, dtype=np.float64).reshape(1, n))[0])

    return ScalarHooks(batched_step, batched_collides, (), "batched-B1")


def state_bounds(problem: PlanningProblem, angle_dims, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sampling bounds for each state coordinate: the map for (x, y), [-pi, pi] for angles, and
    the range of the robot's own ``sample_states`` (padded by 1 %, start included) for the rest."""
    xmin, xmax, ymin, ymax = problem.maze.bounds
    rng = np.random.default_rng(seed)
    s = np.vstack([problem.sample_states(rng, 4096), problem.start[None]])
    lo, hi = s.min(axis=0), s.max(axis=0)
    pad = 0.01 * (hi - lo)
    lo, hi = lo - pad, hi + pad
    lo[0], hi[0], lo[1], hi[1] = xmin, xmax, ymin, ymax
    for d in angle_dims:
        lo[d], hi[d] = -math.pi, math.pi
    hi = np.maximum(hi, lo + 1e-9)
    return lo, hi


# --- the planner --------------------------------------------------------------------------------
# Edge durations left at 0 take the robot's ``planner_defaults["rrt"]`` (ditree_envs.robots): the
# car's tuned on its validation scenarios, the ant's measured by the AntMaze issue.
def check_durations(cfg, resolved: bool = False) -> None:
    """``1 <= min_steps <= max_steps`` where both are set (0 = the robot's default)."""
    lo, hi = cfg.min_steps, cfg.max_steps
    if lo < 0 or hi < 0 or (resolved and lo < 1) or (lo and hi and lo > hi):
        raise ValueError(f"need 1 <= min_steps <= max_steps (0: the robot's default), got {lo}, {hi}")


class OMPLRRT:
    """OMPL 2.0.1's ``control.RRT`` with the project's dynamics and collision test."""

    name = "rrt"

    def __init__(self, **params):
        self.cfg = OMPLRRTConfig(**params)
        check_durations(self.cfg)

    def plan(self, problem: PlanningProblem, budget_s: float, seed: int) -> PlanResult:
        cfg = resolve_robot_defaults(self.cfg, "rrt", problem.robot.name)
        check_durations(cfg, resolved=True)

        def make(oc, si):
            planner = oc.RRT(si)
            planner.setGoalBias(cfg.goal_bias)
            planner.setIntermediateStates(cfg.intermediate_states)
            return planner

        return solve_with_ompl(problem, budget_s, seed, cfg, make, "control.RRT")


def solve_with_ompl(problem: PlanningProblem, budget_s: float, seed: int, cfg, make_planner,
                    label: str, stop_at_first_goal_hit: bool = False) -> PlanResult:
    """Run an OMPL control planner on ``problem`` with the robot's scalar hooks.

    Args:
        cfg: needs ``min_steps``, ``max_steps``, ``state_space``, ``heading_weight`` and
            ``other_weight`` (see :class:`OMPLRRTConfig`); stored with the result.
        make_planner: ``make_planner(oc, si) -> planner`` builds and configures the planner.
        label: the planner's name in ``implementation``.
        stop_at_first_goal_hit: also stop as soon as a state inside the goal is tested (for
            anytime planners such as SST, which keep improving after their first solution).
    """
    deadline = Deadline(budget_s)  # the same budget rule as every planner (inf: until solved)
    t0 = deadline.start
    cfg = resolve_robot_defaults(cfg, "rrt", problem.robot.name)
    # a caller's config may have neither
    problem = problem.with_margin(getattr(cfg, "margin", 0.0)).with_headroom(getattr(cfg, "headroom", 0.0))
    try:
        from ompl import base as ob
        from ompl import control as oc
        from ompl import util as ou
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError("OMPL planners need OMPL: pip install 'ditree[ompl]'") from exc
    import ompl

    ou.setLogLevel(ou.LOG_NONE)  # re-seeding in one process logs a harmless error
    ou.RNG.setSeed(int(seed) + 1)  # OMPL ignores seed 0
    ou.setLogLevel(ou.LOG_ERROR)
    pyrng = random.Random(int(seed) + 1)
    hooks = scalar_hooks(problem)
    n, m = problem.state_dim, problem.action_dim
    dt = problem.dt
    lo, hi = state_bounds(problem, hooks.angle_dims, seed)
    layout = _Layout(ob, cfg, n, hooks.angle_dims, lo, hi)
    space = layout.space

    cspace = oc.RealVectorControlSpace(space, m)
    cb = ob.RealVectorBounds(m)
    for i in range(m):
        cb.setLow(i, float(problem.action_low[i]))
        cb.setHigh(i, float(problem.action_high[i]))
    cspace.setBounds(cb)
    ss = oc.SimpleSetup(cspace)
    si = ss.getSpaceInformation()

    step, collides = hooks.step, hooks.collides
    read, write = layout.read, layout.write
    calls = [0]
    rng_m = range(m)

    def propagate(start, control, duration, result):
        calls[0] += 1
        write(result, step(read(start), [control[i] for i in rng_m]))

    def is_valid(state):
        return not collides(read(state))

    ss.setStatePropagator(propagate)
    ss.setStateValidityChecker(is_valid)
    si.setPropagationStepSize(dt)
    si.setMinMaxControlDuration(cfg.min_steps, cfg.max_steps)

    start = space.allocState()
    write(start, problem.start.tolist())
    ss.setStartState(start)
    goal = _make_goal(ob, si, problem, layout, lo, hi, pyrng, t0)
    ss.setGoal(goal)
    ss.setPlanner(make_planner(oc, si))
    ss.setup()

    status = None
    if not deadline.expired():
        # the Deadline itself, not OMPL's timed condition: that one overflows on a huge budget
        # (1e10 s, inf) and ends at once
        if stop_at_first_goal_hit:
            ptc = ob.PlannerTerminationCondition(
                lambda: goal.first_hit is not None or deadline.expired())
        else:
            ptc = ob.PlannerTerminationCondition(deadline.expired)
        status = ss.solve(ptc)
    elapsed = time.perf_counter() - t0
    solved = status is not None and ss.haveExactSolutionPath()
    if solved and stop_at_first_goal_hit and goal.first_hit is not None:
        elapsed = goal.first_hit

    pd = ob.PlannerData(si)
    ss.getPlannerData(pd)
    version = getattr(ompl, "__version__", None) or _installed_version()
    common = dict(iterations=max(pd.numVertices() - 1, 0), tree_size=pd.numVertices(),
                  params=params_dict(cfg), tree=_tree_edges(pd, read),
                  implementation=f"ompl-{version} {label} ({cfg.state_space}, {hooks.implementation})")
    common["extra"] = {"propagation_steps": calls[0],
                       "status": status.asString() if status is not None else "no time"}
    if not solved:
        return PlanResult.failure(problem, **common)
    path = ss.getSolutionPath()
    controls = [[c[i] for i in rng_m] for c in path.getControls()]
    steps = [int(round(d / dt)) for d in path.getControlDurations()]
    actions = np.repeat(np.asarray(controls, dtype=np.float64).reshape(-1, m), steps, axis=0)
    return finish_path(problem, actions, elapsed, common)


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("ompl")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _power_of_two(x: float) -> bool:
    """Whether multiplying by ``x`` is exact (and so is dividing by it)."""
    return x > 0 and math.frexp(x)[0] == 0.5


class _Layout:
    """How a robot state maps onto an OMPL state: read/write as lists of floats.

    OMPL's distance sees the *metric view* of a state: the coordinates scaled by their weights
    (``realvector``), or R^2 x SO2 x R^k with weighted parts (``compound``), angles wrapped.
    :meth:`read` must give back the robot state bit for bit: ``(x * 0.3) / 0.3`` differs from
    ``x`` in the last bit for about one value in ten, and on a chaotic system (the ant's contacts)
    such differences, made at every propagation step, grow until the path OMPL found no longer
    re-simulates. So the metric view is read back only where scaling is exact (``realvector``
    with weights that are powers of two, the defaults); otherwise the state carries an exact copy
    in a subspace of weight 0, invisible to the distance, which costs about 3x in propagation
    speed. One inexactness stays in the fast view: an angle outside [-pi, pi) (the car integrates
    its heading unwrapped) is wrapped, which moves it by the rounding of a 2 pi shift; the car's
    smooth dynamics do not notice (its re-simulated paths all validate).
    """

    def __init__(self, ob, cfg: OMPLRRTConfig, n: int, angle_dims, lo, hi):
        angles = tuple(d for d in angle_dims if d >= 2)
        w = [1.0, 1.0] + [cfg.heading_weight if i in angles else cfg.other_weight for i in range(2, n)]
        w = [max(x, 1e-6) for x in w]
        two_pi, pi = 2.0 * math.pi, math.pi

        def wrap(vals):
            for d in angles:
                a = vals[d]
                if a >= pi or a < -pi:
                    vals[d] = (a + pi) % two_pi - pi
            return vals

        def real_vector(dims, scale=None, wide=()):
            rv = ob.RealVectorStateSpace(len(dims))
            b = ob.RealVectorBounds(len(dims))
            for j, i in enumerate(dims):
                k = scale[i] if scale else 1.0
                b.setLow(j, -1e9 if i in wide else float(lo[i]) * k)
                b.setHigh(j, 1e9 if i in wide else float(hi[i]) * k)
            rv.setBounds(b)
            return rv

        rng_n = range(n)
        self.exact_copy = cfg.state_space != "realvector" or not all(map(_power_of_two, w))
        if not self.exact_copy:
            # one R^n, scaled by powers of two: exact both ways (angles: see above)
            space = real_vector(rng_n, w)
            inv = [1.0 / x for x in w]

            def read(st):
                v = st[0:n]
                return [v[i] * inv[i] for i in rng_n]

            def write(st, vals):
                vals = wrap(list(vals))
                st[0:n] = [vals[i] * w[i] for i in rng_n]
            self.space, self.read, self.write, self.weights = space, read, write, w
            return

        space = ob.CompoundStateSpace()
        if cfg.state_space == "realvector":
            space.addSubspace(real_vector(rng_n, w), 1.0)

            def write_metric(st, vals):
                st[0][0:n] = [vals[i] * w[i] for i in rng_n]
            exact = 1
        else:
            rest = [i for i in range(2, n) if i not in angles]
            space.addSubspace(real_vector(range(2)), 1.0)
            for _ in angles:
                space.addSubspace(ob.SO2StateSpace(), cfg.heading_weight)
            if rest:
                space.addSubspace(real_vector(rest), cfg.other_weight)
            na, nr = len(angles), len(rest)

            def write_metric(st, vals):
                st[0][0:2] = vals[0:2]
                for j, d in enumerate(angles):
                    st[1 + j].value = vals[d]
                if nr:
                    st[1 + na][0:nr] = [vals[i] for i in rest]
            exact = 1 + na + (1 if nr else 0)
        # the exact state, not in the distance; angles unbounded (they are not wrapped here)
        space.addSubspace(real_vector(rng_n, wide=angles), 0.0)

        def read(st):
            return st[exact][0:n]

        def write(st, vals):
            vals = [float(v) for v in vals]
            st[exact][0:n] = vals
            write_metric(st, wrap(vals))  # the exact copy is already written

        self.space, self.read, self.write, self.weights = space, read, write, w


def _make_goal(ob, si, problem: PlanningProblem, layout: _Layout, lo, hi, pyrng: random.Random,
               t0: float):
    """An (x, y) disc goal region that OMPL can also sample from (so that goal_bias acts).

    ``first_hit`` records the time (since ``t0``) of the first tested state inside the goal.
    """
    gx, gy = float(problem.goal[0]), float(problem.goal[1])
    r = float(problem.goal_tolerance)
    n = problem.state_dim
    read, write = layout.read, layout.write
    lo_l, hi_l = [float(x) for x in lo], [float(x) for x in hi]
    thr = r * (1.0 - 1e-9)  # strictly inside, like problem.goal_reached

    class DiscGoal(ob.GoalSampleableRegion):
        def __init__(self):
            super().__init__(si)
            self.setThreshold(thr)
            self.first_hit = None

        def distanceGoal(self, st):
            v = read(st)
            d = math.hypot(v[0] - gx, v[1] - gy)
            if d < thr and self.first_hit is None:
                self.first_hit = time.perf_counter() - t0
            return d

        def sampleGoal(self, st):
            rho = 0.999 * r * math.sqrt(pyrng.random())
            phi = pyrng.uniform(-math.pi, math.pi)
            v = [pyrng.uniform(lo_l[i], hi_l[i]) for i in range(n)]
            v[0], v[1] = gx + rho * math.cos(phi), gy + rho * math.sin(phi)
            write(st, v)

        def maxSampleCount(self):
            return 1 << 30

    return DiscGoal()


def _tree_edges(pd, read, max_vertices: int = 100_000) -> np.ndarray:
    """Planar tree edges ``[E, 2, 2]`` (parent xy, child xy) from OMPL's PlannerData.

    Only edges among the first ``max_vertices`` vertices (for plots; the export runs in Python).
    """
    nv = min(pd.numVertices(), max_vertices)
    xy = [read(pd.getVertex(i).getState())[0:2] for i in range(nv)]
    edges = [(xy[i], xy[j]) for i in range(nv) for j in pd.getEdges(i) if j < nv]
    return np.asarray(edges, dtype=np.float64).reshape(-1, 2, 2)


