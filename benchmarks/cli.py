"""``ditree-bench``: run planners x scenarios x trials, report, export.

    ditree-bench [run] [options]           run (the default subcommand), then print the table
    ditree-bench report DIR                 tables, curves and an HTML page from DIR/results.csv
    ditree-bench export DIR --ompl-log F    the results as OMPL benchmark logs (Planner Arena)
    ditree-bench list                       registered planners and built-in scenarios
    ditree-bench track DIR                  execute DIR's solved paths on perturbed robots

With no arguments it runs a short default (:data:`DEFAULT_PLANNERS` that are available on
:data:`DEFAULT_SCENARIOS`, :data:`DEFAULT_TRIALS` trials, :data:`DEFAULT_TIME_LIMIT_S` s each)
that finishes in a few minutes on two cores. docs/benchmark.md describes every flag.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import time
import warnings
from pathlib import Path

#: Planners of a run without ``--planners``: those of them that are registered and available.
DEFAULT_PLANNERS = ("rrt", "sst", "ditree")
#: Scenarios, trials and budget of a run without those flags (the README's main-job command).
DEFAULT_SCENARIOS = ("Race", "Corridor", "Warehouse1")
DEFAULT_TRIALS = 2
DEFAULT_TIME_LIMIT_S = 10.0
DEFAULT_WORKERS = max(1, min(2, os.cpu_count() or 1))
SUBCOMMANDS = ("run", "report", "export", "list", "track")


class UsageError(Exception):
    """A bad command line (reported as ``error: ...`` with exit code 2)."""


def _split(values: list[str] | None) -> list[str]:
    out: list[str] = []
    for v in values or []:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="car",
                   help="a robot of the robot registry: car (default), ant, or one a --plugin registers")
    p.add_argument("--planners", action="append", metavar="LIST",
                   help=f"comma-separated planner names, or 'all' (default: those of "
                        f"{','.join(DEFAULT_PLANNERS)} that are available)")
    p.add_argument("--scenarios", action="append", metavar="LIST",
                   help="comma-separated scenario names as in the env ids (Warehouse1,XL3), 'all' "
                        "(the 15 test scenarios), 'validation', 'ood' (the robot's OOD suite: "
                        "ood-car-200 or ood-ant-50), a suite's name, or one of its scenarios "
                        "(ood-car-200.maze-0000) (default: "
                        f"{','.join(DEFAULT_SCENARIOS)}; with --scenario-file: all of its rows)")
    p.add_argument("--scenario-file", metavar="FILE",
                   help="your own scenario table in the paper's CSV format, maps in maps/<maze_name>.csv "
                        "beside it")
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS, help=f"trials per planner and scenario "
                   f"(default {DEFAULT_TRIALS}; the paper's protocol: 20)")
    p.add_argument("--time-limit", type=float, default=DEFAULT_TIME_LIMIT_S, metavar="S",
                   help=f"planning budget per trial in seconds (default {DEFAULT_TIME_LIMIT_S:g}; "
                        "paper: 120)")
    p.add_argument("--workers", type=int, default=DEFAULT_WORKERS, metavar="N",
                   help=f"trials run at once (default {DEFAULT_WORKERS}); with --backend ray and no "
                        "--address, the CPUs of the local Ray")
    p.add_argument("--out", metavar="DIR", help="results folder; rerunning with the same folder resumes "
                   "(default: runs/bench-<robot>-<date>-<time>)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local process pool (default) or a Ray cluster")
    p.add_argument("--address", help="Ray cluster address (e.g. ray://head:10001 or auto); default: start "
                   "a local Ray on 127.0.0.1")
    p.add_argument("--plots", action="store_true", help="one PNG per trial (tree and path on the map) "
                   "under DIR/plots/, drawn after the timed region")
    p.add_argument("--plugin", action="append", metavar="MODULE", default=[],
                   help="import MODULE (a module path or a .py file) that calls register_planner; repeatable")
    p.add_argument("--param", action="append", metavar="PLANNER.KEY=VALUE", default=[],
                   help="set a planner parameter (VALUE parsed as JSON, else a string); repeatable")
    p.add_argument("--grace", type=float, metavar="S",
                   help="seconds past the budget before a trial is hard-killed (default max(5, 10%% of it))")
    p.add_argument("--reference", default="rrt", help="planner the report's relative path length uses")
    p.add_argument("--no-report", action="store_true", help="do not print and write the report at the end")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ditree-bench", description="Benchmark kinodynamic planners on the DiTree mazes.\n"
        "'ditree-bench' alone runs a short default benchmark and prints its table.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command")
    run = sub.add_parser("run", help="run a benchmark (the default)",
                         description="Run planners x scenarios x trials, one process per trial.")
    _add_run_args(run)
    parser.epilog = ("Subcommands: run (default), report DIR, export DIR --ompl-log FILE, list, track DIR.\n"
                     "With no subcommand, the options are those of 'run':\n\n" + run.format_help())
    rep = sub.add_parser("report", help="tables, curves and an HTML page from a results folder")
    rep.add_argument("dir", metavar="DIR")
    rep.add_argument("--reference", default="rrt", help="planner for the relative path length (default rrt)")
    rep.add_argument("--no-html", action="store_true", help="write only the Markdown report")
    exp = sub.add_parser("export", help="write the results in OMPL's benchmark log format")
    exp.add_argument("dir", metavar="DIR")
    exp.add_argument("--ompl-log", required=True, metavar="FILE",
                     help="log file to write (one per scenario, FILE-stem.<scenario>.log, when several)")
    from .tracking import add_track_parser
    add_track_parser(sub)
    lst = sub.add_parser("list", help="registered planners and built-in scenarios")
    lst.add_argument("--robot", default="car")
    lst.add_argument("--plugin", action="append", metavar="MODULE", default=[])
    return parser


# --- resolving the run arguments --------------------------------------------------------------
def param_value(text: str):
    """A planner parameter's VALUE on the command line: JSON where it parses (numbers, booleans,
    lists), else the text itself (``--param``, ``track --replan-param``)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _planner_params(items: list[str], planners: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        name, sep, value = item.partition("=")
        planner, dot, key = name.partition(".")
        if not sep or not dot or not planner or not key:
            raise UsageError(f"--param {item!r}: expected PLANNER.KEY=VALUE, e.g. rrt.goal_bias=0.1")
        if planner not in planners:
            raise UsageError(f"--param {item!r}: planner {planner!r} is not in this run "
                             f"({', '.join(planners)})")
        out.setdefault(planner, {})[key] = param_value(value)
    return out


def _resolve_scenarios(args, robot: str):
    from ditree_envs.maze import MapError
    from ditree_envs.scenarios import (
        TEST_ORDER,
        VALIDATION_ORDER,
        get_scenario,
        read_scenario_file,
        scenario_split,
    )
    from ditree_envs.suites import suite_names, suite_reference, suite_scenarios
    names = _split(args.scenarios)
    if args.scenario_file:
        try:
            table = read_scenario_file(args.scenario_file)
        except MapError as exc:
            raise UsageError(str(exc)) from None
        if not names or names == ["all"]:
            return table
        by_name = {s.name: s for s in table}
        unknown = [n for n in names if n not in by_name]
        if unknown:
            raise UsageError(f"unknown scenario(s) {', '.join(unknown)} in {args.scenario_file}; "
                             f"it has: {', '.join(by_name)}")
        return [by_name[n] for n in names]
    if not names:
        names = list(DEFAULT_SCENARIOS)
    out = []
    loaded: dict = {}
    for n in names:
        try:
            if n == "all":
                out += scenario_split("test", robot)
            elif n == "validation":
                out += scenario_split("validation", robot)
            elif suite_reference(n):
                out += suite_scenarios(n, robot, loaded=loaded)
            else:
                out.append(get_scenario(n, robot))
        except KeyError:
            raise UsageError(f"unknown scenario {n!r}; known: all, validation, ood (the robot's "
                             f"suite), {', '.join(suite_names())}, "
                             f"{', '.join(TEST_ORDER + VALIDATION_ORDER)}") from None
        except MapError as exc:  # a suite that cannot be loaded (SuiteError) or generated
            raise UsageError(str(exc)) from None
    return list({s.name: s for s in out}.values())


def _resolve_planners(args, registered: list[str]) -> tuple[list[str], bool]:
    """(planner names, whether they were asked for explicitly)."""
    names = _split(args.planners)
    if not names:
        return [p for p in DEFAULT_PLANNERS if p in registered], False
    if "all" in names:
        names = registered + [n for n in names if n != "all" and n not in registered]
    unknown = [n for n in names if n not in registered]
    if unknown:
        known = ", ".join(registered) or "none"
        raise UsageError(f"unknown planner(s) {', '.join(unknown)}; registered: {known} "
                         f"(add your own with --plugin MODULE)")
    return list(dict.fromkeys(names)), True


def _check_problems(robot: str, scenarios) -> None:
    """Build each scenario's problem once here (the validator needs them too): a missing robot
    dependency or a broken map stops the run before it starts, not trial by trial."""
    from .runner import make_problem, trial_seed
    for sc in scenarios:
        try:
            make_problem(robot, sc, trial_seed(sc.name, 0))
        except Exception as exc:  # noqa: BLE001
            raise UsageError(f"cannot build the {robot} problem of scenario {sc.name!r}: "
                             f"{type(exc).__name__}: {exc}") from None


def _check_seconds(flag: str, value: float, zero_ok: bool) -> None:
    """A duration flag: finite, > 0 (or >= 0) and at most :data:`benchmarks.runner.MAX_SECONDS`."""
    from .runner import MAX_SECONDS

    low_ok = value >= 0 if zero_ok else value > 0
    if not (math.isfinite(value) and low_ok and value <= MAX_SECONDS):
        raise UsageError(f"{flag} must be {'>= 0' if zero_ok else '> 0'} seconds and at most "
                         f"{MAX_SECONDS} (about 11.6 days), got {value:g}")


def _check_out(out: Path) -> None:
    """The results folder: a folder, or a path where one can be made."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; give a folder (new, or one to resume)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the results folder: {exc.strerror or exc}") from None


def _default_out(robot: str) -> Path:
    return Path("runs") / f"bench-{robot}-{time.strftime('%Y%m%d-%H%M%S')}"


def cmd_run(args) -> int:
    from planners.base import planner_names

    from .runner import ROBOT_ENVS, BenchConfig, load_plugins, probe_planners, run_benchmark
    from .store import StoreError

    _check_seconds("--time-limit", args.time_limit, zero_ok=False)
    if args.trials < 1:
        raise UsageError(f"--trials must be at least 1, got {args.trials}")
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    if args.grace is not None:
        _check_seconds("--grace", args.grace, zero_ok=True)
    if args.address and args.backend != "ray":
        raise UsageError("--address needs --backend ray")
    if args.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UsageError("--backend ray needs ray: pip install 'ditree[ray]'") from None
        from .ray_backend import RayBackendError, check_address
        try:
            check_address(args.address)
        except RayBackendError as exc:
            raise UsageError(str(exc)) from None
    plugins = tuple(str(Path(p).resolve()) if p.endswith(".py") else p for p in _split(args.plugin))
    try:
        load_plugins(plugins)
    except Exception as exc:  # noqa: BLE001  (any failure of a user's module is a usage error)
        raise UsageError(f"--plugin: cannot import {', '.join(plugins)}: "
                         f"{type(exc).__name__}: {exc}") from None
    if args.robot not in ROBOT_ENVS:  # after the plugins, which may register robots
        raise UsageError(f"unknown robot {args.robot!r}; choose from {', '.join(ROBOT_ENVS)}")
    scenarios = _resolve_scenarios(args, args.robot)
    registered = planner_names()
    planners, explicit = _resolve_planners(args, registered)
    params = _planner_params(args.param, planners)

    _check_problems(args.robot, scenarios)
    probes = probe_planners(planners, params, plugins, workers=args.workers, robot=args.robot)
    usable, planner_params = [], {}
    for name in planners:
        pr = probes[name]
        if pr.ok:
            usable.append(name)
            planner_params[name] = pr.params
        elif pr.missing_module:
            print(f"skipping planner {name!r}: its optional dependency {pr.missing_module!r} is not "
                  f"installed ({pr.error})", file=sys.stderr)
        elif explicit or name in params:  # asked for, or given --param: the user's to fix
            raise UsageError(f"planner {name!r} cannot be built with params {params.get(name, {})}: "
                             f"{pr.error}")
        else:
            print(f"skipping planner {name!r}: {pr.error}", file=sys.stderr)
    if not usable:
        wanted = ", ".join(planners) or ", ".join(DEFAULT_PLANNERS)
        known = ", ".join(registered) or "none"
        raise UsageError(f"no planner to run (wanted: {wanted}; registered: {known})")

    out = Path(args.out) if args.out else _default_out(args.robot)
    _check_out(out)
    cfg = BenchConfig(robot=args.robot, planners=usable, scenarios=scenarios, trials=args.trials,
                      time_limit_s=float(args.time_limit), out_dir=out, workers=args.workers,
                      backend=args.backend, address=args.address, plot=args.plots, plugins=plugins,
                      params=params, grace_s=args.grace, planner_params=planner_params,
                      command_line=shlex.join(["ditree-bench", *sys.argv[1:]]))
    n = len(usable) * len(scenarios) * args.trials
    print(f"ditree-bench: {args.robot}, planners {', '.join(usable)}, {len(scenarios)} scenario(s), "
          f"{args.trials} trial(s) each ({n} in all), {args.time_limit:g} s per trial, "
          f"{_where(args)} -> {out}", file=sys.stderr)
    from .ray_backend import RayBackendError
    try:
        counts = run_benchmark(cfg, progress=not args.no_progress)
    except (StoreError, RayBackendError) as exc:
        raise UsageError(str(exc)) from None
    if counts.get("invalid"):
        print(f"WARNING: {counts['invalid']} returned solution(s) failed validation (see the report)",
              file=sys.stderr)
    if not args.no_report:
        from .report import write_report
        write_report(out, reference=args.reference)
    return 0


def _where(args) -> str:
    if args.backend == "ray" and args.address:
        return f"the Ray cluster at {args.address}"
    return f"{args.workers} worker(s), {args.backend} backend"


def cmd_report(args) -> int:
    from .report import write_report
    d = Path(args.dir)
    if not (d / "results.csv").is_file():
        raise UsageError(f"no results.csv in {d}")
    try:
        write_report(d, reference=args.reference, html_page=not args.no_html)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_export(args) -> int:
    from .ompl_log import export_ompl_log
    d = Path(args.dir)
    if not (d / "results.csv").is_file():
        raise UsageError(f"no results.csv in {d}")
    try:
        files = export_ompl_log(d, args.ompl_log)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for f in files:
        print(f)
    names = " ".join(shlex.quote(str(f)) for f in files)
    print(f"next: ompl_benchmark_statistics {names} -d benchmark.db   (then load benchmark.db in "
          f"Planner Arena)", file=sys.stderr)
    return 0


def cmd_list(args) -> int:
    from ditree_envs.scenarios import scenarios
    from planners.base import planner_names

    from .runner import load_plugins
    load_plugins(_split(args.plugin))
    print("planners: " + ", ".join(planner_names()))
    table = scenarios(args.robot)
    for split in ("test", "validation"):
        names = [n for n, s in table.items() if s.split == split]
        print(f"{split} scenarios ({args.robot}): " + ", ".join(names))
    from ditree_envs.suites import read_spec, suites_for
    suites = [f"{n} ({read_spec(n).count} generated scenarios)" for n in suites_for(args.robot)]
    print(f"ood suites ({args.robot}, --scenarios ood): " + (", ".join(suites) or "none"))
    return 0


def cmd_track(args) -> int:
    from .store import StoreError
    from .tracking import TrackError
    from .tracking import cmd_track as track
    try:
        return track(args)
    except (TrackError, StoreError) as exc:
        raise UsageError(str(exc)) from None


def _show_store_warnings(command: str) -> None:
    """Print a :class:`~benchmarks.store.StoreWarning` (lines of results.csv that were dropped)
    as one plain line, every time; other warnings as usual."""
    from .store import StoreWarning

    shown = warnings.showwarning

    def show(message, category, *rest, **kw) -> None:
        if issubclass(category, StoreWarning):
            print(f"ditree-bench {command}: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, *rest, **kw)

    warnings.simplefilter("always", StoreWarning)
    warnings.showwarning = show


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help")):
        argv = ["run", *argv]
    parser = build_parser()
    args = parser.parse_args(argv)
    command = {"run": cmd_run, "report": cmd_report, "export": cmd_export, "list": cmd_list,
               "track": cmd_track}[args.command]
    try:
        with warnings.catch_warnings():
            _show_store_warnings(args.command)
            return command(args)
    except UsageError as exc:
        parser.exit(2, f"ditree-bench {args.command}: error: {exc}\n")
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
