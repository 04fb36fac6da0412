"""Where a tree planner's planning time goes, phase by phase, on validation scenarios.

    python -m benchmarks.profile_ditree [--robot car|ant] [--planner ditree] [--seeds 3]
        [--scenario-file FILE] [--budget 20] [--param KEY=VALUE ...]
        [--variant LABEL=PLANNER[,KEY=VALUE...] ...]

Runs the planner in this process (one thread) on the robot's validation scenarios (and the
scenarios of ``--scenario-file``, e.g. a generated validation split from ``ditree-maps generate
--seed 1000``) and times the leaf operations of every search by wrapping them:

* ``local_map``: the policy's occupancy crops (``robot.local_map``);
* ``features``: the rest of the policy's inputs (robot observation, relative goal, normalisation
  and conditioning features);
* ``network``: the velocity network (ONNX Runtime or torch);
* ``propagation``: ``problem.propagate``, in the sampler (closed-loop chunks) and the tree;
* ``collision``: ``problem.is_valid`` and ``problem.goal_reached``;
* ``nearest_neighbour``: the nearest-neighbour index (queries, inserts, removals);
* ``other``: what is left of the planning time (the tree's Python, target sampling, bookkeeping).

The wrappers are installed only by this script; the planner's own code is not changed, and the
wrappers' overhead (about a microsecond per call) lands in the phases. The planning time per
trial is the planner's ``time_to_solution_s`` for solved trials and the budget otherwise; shares
are of the summed planning time over all trials. Also printed: calls and rows per network call,
and the per-row cost of each phase.

With ``--variant`` several planners or settings run on the same trials, interleaved trial by
trial (so a change in the machine's load hits them alike), each with its own profile, and the
time ratios to the first variant are paired by trial. Solutions are validated (outside the
timing) for path length, smoothness and clearance.

It refuses test maps and OOD suites like ``benchmarks.tune_baselines``: it is for choosing
settings.
"""

from __future__ import annotations

import argparse
import functools
import re
import time
from collections import defaultdict

import numpy as np

from ditree_envs.robots import robot_names

PHASES = ("local_map", "features", "network", "propagation", "collision", "nearest_neighbour", "other")


class Profile:
    """Seconds, calls and rows per phase of one planner variant."""

    def __init__(self):
        self.seconds = defaultdict(float)
        self.calls = defaultdict(int)
        self.rows = defaultdict(int)


class Switch:
    """Which :class:`Profile` the wrappers write into now (several variants share the wrappers)."""

    def __init__(self, active: Profile):
        self.active = active
        self._depth = 0

    def wrap(self, phase: str, fn, rows_of=None):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if self._depth:  # a leaf called inside another leaf counts once, in the outer one
                return fn(*args, **kwargs)
            self._depth += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                prof = self.active
                prof.seconds[phase] += time.perf_counter() - t0
                prof.calls[phase] += 1
                if rows_of is not None:
                    prof.rows[phase] += rows_of(args, kwargs)
                self._depth -= 1
        return timed


def _rows(i):
    def count(args, kwargs):
        a = args[i]
        return int(np.asarray(a).shape[0]) if np.ndim(a) else 1
    return count


def instrument(profile: Switch, robot: str) -> list[tuple[object, str, object]]:
    """Wrap the leaf operations (for ``robot``'s model class); returns what to restore with
    :func:`restore`."""
    from ditree_envs.problem import PlanningProblem
    from ditree_envs.robots import get_robot
    from planners.learning import policy
    from planners.learning.features import RobotFeatures
    from planners.nn import NearestNeighbors

    saved = []

    def patch(owner, name, phase, rows_of=None):
        fn = getattr(owner, name)
        saved.append((owner, name, fn))
        setattr(owner, name, profile.wrap(phase, fn, rows_of))

    patch(PlanningProblem, "propagate", "propagation", _rows(1))
    patch(PlanningProblem, "is_valid", "collision", _rows(1))
    patch(PlanningProblem, "goal_reached", "collision", _rows(1))
    for name in ("nearest", "add", "remove"):
        patch(NearestNeighbors, name, "nearest_neighbour")
    robot_cls = type(get_robot(robot).model)
    patch(robot_cls, "local_map", "local_map", _rows(2))  # (self, maze, states)
    patch(robot_cls, "relative_goal", "features")
    patch(RobotFeatures, "robot_obs", "features")
    patch(policy, "condition_features", "features")
    # the network: the policy's velocity function, whichever backend
    original_setup = policy.FlowPolicy._setup

    def setup(self, cfg, norm, robot, euler_steps, backend, velocity):
        original_setup(self, cfg, norm, robot, euler_steps, backend,
                       profile.wrap("network", velocity, _rows(0)))

    saved.append((policy.FlowPolicy, "_setup", original_setup))
    policy.FlowPolicy._setup = setup
    return saved


def restore(saved) -> None:
    for owner, name, fn in reversed(saved):
        setattr(owner, name, fn)


def profile_variants(robot: str, variants: dict[str, tuple[str, dict]], scenarios, seeds: int,
                     budget_s: float) -> dict[str, tuple[Profile, list[dict]]]:
    """Plan every (scenario, seed) with every variant (``label -> (planner, params)``) in this
    process under the wrappers, the variants interleaved trial by trial so that a change in the
    machine's load hits them alike. Returns ``label -> (profile, trials)``; a trial is a dict
    (scenario, seed, solved, planning time, path length, smoothness, clearance, uniform rows)."""
    from benchmarks.trials import make_problem, trial_seed
    from benchmarks.validate import validate_solution
    from planners.base import make_planner, prepare_planner

    out = {label: (Profile(), []) for label in variants}
    switch = Switch(Profile())
    saved = instrument(switch, robot)
    try:
        planners = {label: make_planner(name, **params) for label, (name, params) in variants.items()}
        for sc in scenarios:
            for t in range(seeds):
                seed = trial_seed(sc.name, t)
                problem = make_problem(robot, sc, seed=seed)
                for label, planner in planners.items():
                    prof, trials = out[label]
                    switch.active = Profile()  # the load is not planning
                    prepare_planner(planner, problem)
                    switch.active = prof
                    before = {p: prof.seconds[p] for p in PHASES}
                    res = planner.plan(problem, budget_s, seed)
                    switch.active = Profile()
                    spent = res.time_to_solution_s if res.success else budget_s
                    trial = {"scenario": sc.name, "seed": seed, "solved": bool(res.success),
                             "planning_s": float(spent), "length_m": res.path_length_m,
                             "uniform_rows": res.extra.get("uniform_rows"),
                             "policy_rows": res.extra.get("policy_rows"),
                             "phases": {p: prof.seconds[p] - before[p] for p in PHASES}}
                    if res.success:
                        v = validate_solution(problem, res.actions, res.states)
                        trial.update(valid=v.valid, smoothness=v.smoothness, clearance_m=v.min_clearance_m)
                    trials.append(trial)
    finally:
        restore(saved)
    return out


def summarise(prof: Profile, trials: list[dict]) -> str:
    total = sum(t["planning_s"] for t in trials)
    leaf = {p: sum(t["phases"][p] for t in trials) for p in PHASES if p != "other"}
    leaf["other"] = max(0.0, total - sum(leaf.values()))
    solved = sum(t["solved"] for t in trials)
    times = np.array([t["planning_s"] if t["solved"] else np.inf for t in trials])
    lines = [f"{len(trials)} trials, {solved} solved, median planning time {np.median(times):.3f} s, "
             f"summed {total:.2f} s",
             f"{'phase':<18} {'seconds':>8} {'share':>7} {'calls':>7} {'rows/call':>9} {'us/row':>8}"]
    for p in PHASES:
        calls, rows = prof.calls.get(p, 0), prof.rows.get(p, 0)
        per_row = f"{1e6 * leaf[p] / rows:8.1f}" if rows else f"{'':>8}"
        rpc = f"{rows / calls:9.1f}" if calls and rows else f"{'':>9}"
        share = 100 * leaf[p] / max(total, 1e-12)
        lines.append(f"{p:<18} {leaf[p]:8.3f} {share:6.1f}% {calls:7d} {rpc} {per_row}")
    lines.append("")
    lines.append(f"{'group':<12} {'trials':>6} {'solved':>6} {'median s':>9} {'mean s':>8} {'length m':>9}"
                 f" {'smooth':>7} {'clear m':>8} {'uniform rows':>12}")
    groups = sorted({_group(t["scenario"]) for t in trials})
    for group in groups + (["all"] if len(groups) > 1 else []):
        ts = [t for t in trials if group == "all" or _group(t["scenario"]) == group]
        tt = np.array([t["planning_s"] if t["solved"] else np.inf for t in ts])
        ok = [t for t in ts if t["solved"]]
        u = [t["uniform_rows"] / max(1, t["uniform_rows"] + t["policy_rows"]) for t in ts
             if t["uniform_rows"] is not None]

        def mean(key, ok=ok):
            vals = [t[key] for t in ok if t.get(key) is not None]
            return float(np.mean(vals)) if vals else float("nan")

        lines.append(f"{group:<12} {len(ts):6d} {len(ok):6d} {np.median(tt):9.3f} "
                     f"{np.mean([t['planning_s'] for t in ts]):8.3f} {mean('length_m'):9.1f} "
                     f"{float(np.median([t['smoothness'] for t in ok])) if ok else float('nan'):7.3f} "
                     f"{mean('clearance_m'):8.3f} {(f'{100 * np.mean(u):11.0f}%') if u else '':>12}")
    invalid = sum(1 for t in ok_all(trials) if not t.get("valid", True))
    if invalid:
        lines.append(f"INVALID solutions: {invalid}")
    return "\n".join(lines)


def ok_all(trials: list[dict]) -> list[dict]:
    return [t for t in trials if t["solved"]]


def paired_ratio(base: list[dict], other: list[dict]) -> tuple[float, float]:
    """Geometric mean and median of ``other``'s planning time over ``base``'s, trial by trial
    (an unsolved trial counts its budget)."""
    r = np.array([o["planning_s"] / max(b["planning_s"], 1e-6) for b, o in zip(base, other)])
    return float(np.exp(np.mean(np.log(r)))), float(np.median(r))


def _group(name: str) -> str:
    """A generated map's family (``warehouse-s1000-0003`` -> warehouse), else "mazes"."""
    head, sep, _ = name.partition("-s")
    return head if sep else "mazes"


def _variant(text: str, parse) -> tuple[str, tuple[str, dict]]:
    """``LABEL=PLANNER[,KEY=VALUE...]`` -> (label, (planner, params))."""
    label, sep, rest = text.partition("=")
    # commas inside brackets belong to a list value (KEY=[0.05,0])
    parts = [x for x in re.split(r",(?![^\[]*\])", rest) if x] if sep else []
    if not label or not parts:
        raise ValueError(f"--variant {text!r}: expected LABEL=PLANNER[,KEY=VALUE...]")
    params = {}
    for kv in parts[1:]:
        k, eq, v = kv.partition("=")
        if not eq:
            raise ValueError(f"--variant {text!r}: {kv!r} is not KEY=VALUE")
        params[k] = parse(v)
    return label, (parts[0], params)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="car", choices=robot_names())
    p.add_argument("--planner", default="ditree")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="a tunable of --planner (repeatable)")
    p.add_argument("--variant", action="append", default=[], metavar="LABEL=PLANNER[,KEY=VALUE...]",
                   help="compare several planners or settings, interleaved trial by trial (repeatable; "
                        "replaces --planner/--param; the first is the reference of the time ratios)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--budget", type=float, default=20.0)
    p.add_argument("--scenario-file", action="append", default=[],
                   help="more scenarios (validation maps only), e.g. a generated validation split")
    p.add_argument("--no-builtin", action="store_true", help="skip the robot's validation scenarios")
    args = p.parse_args(argv)

    import onnxruntime  # noqa: F401  (imported before torch could be)

    from benchmarks.tune_baselines import _parse_value, tuning_scenarios

    try:
        scenarios = tuning_scenarios(args.robot, args.scenario_file, builtin=not args.no_builtin)
    except ValueError as exc:
        p.error(str(exc))
    try:
        if args.variant:
            variants = dict(_variant(v, _parse_value) for v in args.variant)
        else:
            variants = {args.planner: (args.planner, {k: _parse_value(v) for k, _, v in
                                                      (kv.partition("=") for kv in args.param)})}
    except ValueError as exc:
        p.error(str(exc))
    results = profile_variants(args.robot, variants, scenarios, args.seeds, args.budget)
    print(f"{args.robot}, {len(scenarios)} scenarios x {args.seeds} seeds, budget {args.budget:g} s, "
          f"one thread, variants interleaved trial by trial")
    base = None
    for label, (prof, trials) in results.items():
        name, params = variants[label]
        print(f"\n=== {label}: {name} {params or '(defaults)'}")
        print(summarise(prof, trials))
        if base is None:
            base = trials
        else:
            g, m = paired_ratio(base, trials)
            print(f"planning time / {next(iter(results))}'s, paired by trial: geometric mean {g:.2f}, "
                  f"median {m:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
