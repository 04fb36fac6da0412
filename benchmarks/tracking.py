"""``ditree-bench track DIR``: execute every solved trial of a results folder on a perturbed robot.

``run`` keeps each solved trial's validated actions under ``DIR/paths/``
(:func:`~benchmarks.store.path_file`); the path is rebuilt from them by re-simulation from the
scenario's start, without planning again (``path_source`` ``recorded``). That is also what makes
an anytime planner's path trackable: its result depends on how far it got in its budget, so a
re-plan would not find it again. A folder written before paths were kept falls back to planning
each solved trial again in this process with the same planner, parameters, seed and budget
(``re-planned``). Either way the path must be the one the results row describes (same number of
steps, same length to 1e-6 relative), or the trial's rows say so (``reproduced`` False, with the
numbers) and it is not executed. Each path is then executed on ``--perturbations`` seeded
perturbed robots per ``--levels`` level with each controller (car: ``open-loop``, ``tracker`` =
:data:`DEFAULT_CAR_TRACKER`, ``mpc``, ``pure-pursuit``; ant: ``open-loop``; both: ``replan``,
the receding-horizon executor of :mod:`planners.online`). Perturbation seeds depend on
(scenario, trial, index) only, so every planner and controller meets the same perturbed robots.

Rows go to ``DIR/tracking.csv`` through :class:`benchmarks.store.ResultStore` (durable appends,
torn tails cut, keys already present skipped): a killed run loses at most the trial in progress.
"""

from __future__ import annotations

import json
import math
import re
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .store import (
    ResultStore,
    artefact_stem,
    format_value,
    now_iso,
    path_file,
    read_actions,
    read_results,
    scan_results,
)

TRACK_FILE = "tracking.csv"
TRACK_COLUMNS = [
    "robot", "planner", "scenario", "trial", "controller", "level", "perturbation_seed", "reached",
    "collided", "first_collision_s", "mean_deviation_m", "p95_deviation_m", "max_deviation_m",
    "duration_s", "planned_duration_s", "replans", "failed_replans", "rescued_replans", "kept_plans",
    "stop", "planning_s", "reproduced", "path_source", "perturbation", "settings", "video", "error",
    "finished_at",
]
TRACK_KEY = ("robot", "planner", "scenario", "trial", "controller", "level", "perturbation_seed")
#: The car's feedback controller behind ``tracker``: the better of the two on the validation
#: scenarios (docs/execution.md).
DEFAULT_CAR_TRACKER = "mpc"
ROBOT_CONTROLLERS = {"car": ("open-loop", "tracker", "mpc", "pure-pursuit", "replan"),
                     "ant": ("open-loop", "replan")}
DEFAULT_CONTROLLERS = {"car": ("open-loop", "tracker"), "ant": ("open-loop",)}
#: Videos at most this many frames (the stride grows for long executions).
MAX_FRAMES = 160
MAX_VIDEO_PX = 480


class TrackError(ValueError):
    """A results folder or a setting that ``track`` cannot use."""


def track_key(row: dict[str, Any]) -> tuple[str, ...]:
    return tuple(format_value(row.get(k)) for k in TRACK_KEY)


def perturbation_seed(scenario: str, trial: int, index: int) -> int:
    """The seed of the ``index``-th perturbed robot of a trial (the same for every planner)."""
    return zlib.crc32(f"track#{scenario}#{trial}#{index}".encode()) & 0x7FFFFFFF


@dataclass
class TrackConfig:
    """What ``track`` runs (see ``ditree-bench track --help``)."""

    dir: Path
    controllers: list[str] | None = None
    levels: list[float] = field(default_factory=lambda: [1.0])
    perturb: dict[str, float] = field(default_factory=dict)
    perturbations: int = 1
    planners: list[str] | None = None
    scenarios: list[str] | None = None
    trials: int | None = None
    replan: bool = False
    # the replanning settings: None = the robot's default (REPLAN_DEFAULTS); 0 = off
    execute_s: float | None = None
    replan_budget_s: float | None = None
    replan_deviation_m: float | None = None
    local_goal_m: float | None = None
    plan_budget_s: float | None = None
    retry_budget_s: float | None = None
    keep_s: float | None = None
    keep_tolerance_m: float | None = None
    replan_params: dict[str, Any] = field(default_factory=dict)
    # planner parameters of the retries of a failed replan, in order (None: the robot's default)
    retry_params: list[dict[str, Any]] | None = None
    video: bool = False
    video_limit: int = 2


#: What ``track --replan`` does unless told otherwise (chosen on validation maps, docs/execution.md):
#: the car replans from scratch every 2 s, each segment tracked by the MPC; the ant replans every
#: 0.25 s towards a point 4 m ahead on its first plan, each replan at most 2 s, with a 0.3 m margin,
#: each segment replayed open loop.
REPLAN_DEFAULTS: dict[str, dict[str, Any]] = {
    "car": {"execute_s": 2.0},
    "ant": {"execute_s": 0.25, "local_goal_m": 4.0, "plan_budget_s": 2.0, "replan_params": {"margin": 0.3}},
}


def replan_settings(robot: str, cfg: TrackConfig, trial_params: dict | None = None) -> tuple[dict, dict]:
    """``(OnlineConfig keyword arguments but the budget, the replans' planner parameters)``: the
    robot's :data:`REPLAN_DEFAULTS` where ``cfg`` leaves a setting None, off where it says 0; the
    parameters are the trial's, then the robot's replan defaults, then ``cfg.replan_params``."""
    d = REPLAN_DEFAULTS.get(robot, {})
    kw: dict[str, float | None] = {}
    for k in ("execute_s", "replan_deviation_m", "local_goal_m", "plan_budget_s", "retry_budget_s", "keep_s",
              "keep_tolerance_m"):
        v = getattr(cfg, k)
        v = d.get(k) if v is None else v
        kw[k] = float(v) if v else None
    kw["execute_s"] = kw["execute_s"] or 2.0
    return kw, {**(trial_params or {}), **d.get("replan_params", {}), **cfg.replan_params}


def retry_settings(robot: str, cfg: TrackConfig, params: dict) -> list[dict]:
    """The planner parameters of each retry of a failed replan: the replans' ``params`` with
    each of ``cfg.retry_params`` (the robot's ``retry_params`` default when None) over them."""
    rungs = REPLAN_DEFAULTS.get(robot, {}).get("retry_params", []) if cfg.retry_params is None \
        else cfg.retry_params
    return [{**params, **r} for r in rungs]


def _changed(over: dict, base: dict) -> dict:
    """The items of ``over`` that ``base`` lacks or holds another value for."""
    return {k: v for k, v in over.items() if base.get(k, None) != v}


def _items(d: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in d.items())


def perturbation_for(robot: str, options: dict[str, float]):
    """The robot's default perturbation with ``options`` changed (an unknown key is an error)."""
    if robot == "car":
        from ditree_envs.car.perturbed import CarPerturbation
        return CarPerturbation.from_options(options)
    from .track_ant import AntPerturbation
    return AntPerturbation.from_options(options)


def resolve_controllers(robot: str, names: list[str] | None, replan: bool) -> list[str]:
    """Controller names for ``robot`` (``tracker`` resolved); an unknown or unreachable one is a
    TrackError naming it."""
    names = list(names) if names else list(DEFAULT_CONTROLLERS[robot])
    if replan and "replan" not in names:
        names.append("replan")
    bad = [n for n in names if n not in ROBOT_CONTROLLERS[robot]]
    if bad:
        raise TrackError(f"controller(s) {', '.join(bad)} cannot run on the {robot}; it has "
                         f"{', '.join(ROBOT_CONTROLLERS[robot])}")
    out = [DEFAULT_CAR_TRACKER if (n == "tracker" and robot == "car") else n for n in names]
    return list(dict.fromkeys(out))


def solved_trials(directory: Path) -> tuple[str, list[dict[str, Any]]]:
    """The robot and the solved rows of a results folder; a TrackError when there is nothing to
    track (no file, no solved trial, several robots, a robot without an execution model)."""
    try:
        rows = read_results(directory)
    except (FileNotFoundError, ValueError) as exc:
        raise TrackError(str(exc)) from None
    solved = [r for r in rows if r.get("status") == "solved" and r.get("success")]
    if not solved:
        raise TrackError(f"{directory / 'results.csv'} has no solved trials to execute "
                         f"({len(rows)} trial(s), none solved)")
    robots = sorted({r["robot"] for r in solved})
    if len(robots) > 1:
        raise TrackError(f"{directory} holds solved trials of several robots ({', '.join(robots)}); "
                         f"track one robot's folder at a time")
    robot = robots[0]
    if robot not in ROBOT_CONTROLLERS:
        raise TrackError(f"{directory} holds {robot!r} results; track executes car and ant paths "
                         f"only (no perturbed model of {robot!r})")
    return robot, solved


# --- one trial -------------------------------------------------------------------------------
class _Replanner:
    """A recorded trial's path: rebuilt from the actions ``run`` kept, or planned again in this
    process (one planner object per (name, params), shared with the ``replan`` controller)."""

    def __init__(self) -> None:
        self._planners: dict[tuple[str, str], Any] = {}

    def planner(self, name: str, params: dict):
        from planners.base import make_planner
        key = (name, json.dumps(params, sort_keys=True))
        if key not in self._planners:
            self._planners[key] = make_planner(name, **params)
        return self._planners[key]

    def path(self, row: dict[str, Any], directory: Path) -> tuple[Any, Any, str, str]:
        """(problem, validation, message, source): the trial's path rebuilt from the actions
        ``run`` kept (``paths/``, :func:`~benchmarks.store.read_actions`; source
        ``"recorded"``), or, for a folder without them, planned again (:meth:`replan`; source
        ``"re-planned"``), then validated. The message is empty when the path is the one the
        results row describes (the same steps and length), and says why not otherwise."""
        from .trials import make_problem
        from .validate import validate_solution

        try:
            actions = read_actions(directory, row["planner"], row["scenario"], int(row["trial"]))
        except ValueError as exc:
            return None, None, str(exc), "recorded"
        problem = make_problem(row["robot"], _scenario_of(row, directory), int(row["seed"]))
        if actions is None:
            source, invalid, what = "re-planned", "the re-planned path", "the re-plan"
            result = self.replan(row, problem)
            if not result.success:
                return problem, None, "the re-plan found no path", source
            v = validate_solution(problem, result.actions, result.states)
        else:
            source = "recorded"
            where = path_file(row["planner"], row["scenario"], int(row["trial"]))
            invalid = what = f"the recorded path {where}"
            v = validate_solution(problem, actions)
        if not v.valid:
            return problem, None, f"{invalid} is invalid: {v.message}", source
        return problem, v, _mismatch(v, row, what), source

    def replan(self, row: dict[str, Any], problem):
        """The recorded trial planned again on ``problem`` (its scenario and seed) with the
        row's planner, parameters, seed and budget: the planner's result."""
        from planners.base import prepare_planner

        planner = self.planner(row["planner"], json.loads(row.get("params") or "{}"))
        prepare_planner(planner, problem)
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)
        return planner.plan(problem, float(row.get("time_limit_s") or 120.0), int(row["seed"]))


def _mismatch(v, row: dict[str, Any], what: str) -> str:
    """Why the validated path ``v`` is not the one the results row describes (its steps and
    length, to 1e-6), or ``""`` when it is."""
    steps, length = row.get("path_steps"), row.get("path_length_m")
    if steps is not None and (v.steps != int(steps) or not math.isclose(
            v.path_length_m, float(length), rel_tol=1e-6, abs_tol=1e-6)):
        return (f"{what} did not reproduce the recorded path: {v.steps} steps, "
                f"{v.path_length_m:.6g} m against {int(steps)} steps, {float(length):.6g} m")
    return ""


def _recorded_configs(directory: Path) -> list[dict]:
    """The ``config`` of every run the folder's ``run.json`` recorded, oldest first."""
    from .store import read_sidecar
    return [run.get("config") or {} for run in read_sidecar(directory).get("runs", [])]


def _load_recorded_plugins(directory: Path) -> None:
    """Import the plugins the folder's runs recorded in ``run.json`` (``--plugin``), so that a
    trial of a plugin's planner can be planned again; a plugin that no longer imports is an error."""
    from .trials import load_plugins
    plugins = list(dict.fromkeys(p for cfg in _recorded_configs(directory) for p in cfg.get("plugins") or []))
    try:
        load_plugins(plugins)
    except Exception as exc:  # noqa: BLE001 - any import failure is the user's to fix
        raise TrackError(f"{directory}/run.json: the runs used --plugin {', '.join(plugins)}, which "
                         f"does not import here: {type(exc).__name__}: {exc}") from None


_SCENARIOS: dict[tuple[str, str], Any] = {}


def _recorded_scenarios(directory: Path) -> dict[str, Any]:
    """The scenarios the runs of a results folder recorded in ``run.json`` (a user's scenario
    file's rows included), by name."""
    from ditree_envs.scenarios import Scenario

    out = {}
    for cfg in _recorded_configs(directory):
        for sc in cfg.get("scenarios") or []:
            try:
                out[sc["name"]] = Scenario(**{**sc, "start_cell": tuple(sc["start_cell"]),
                                              "goal_cell": tuple(sc["goal_cell"])})
            except (TypeError, KeyError):
                continue
    return out


def _scenario_of(row: dict[str, Any], directory: Path | None = None):
    """The scenario of a results row: as ``run.json`` recorded it, else built in or from a suite."""
    from ditree_envs.scenarios import get_scenario
    from ditree_envs.suites import suite_reference, suite_scenarios

    key = (row["robot"], row["scenario"])
    recorded = _recorded_scenarios(directory) if directory is not None and key not in _SCENARIOS else {}
    if key not in _SCENARIOS and row["scenario"] in recorded:
        _SCENARIOS[key] = recorded[row["scenario"]]
    if key not in _SCENARIOS:
        try:
            _SCENARIOS[key] = get_scenario(row["scenario"], row["robot"])
        except KeyError:
            found = None
            ref = suite_reference(row["scenario"])
            if ref:
                for sc in suite_scenarios(row["scenario"], row["robot"]):
                    if sc.name == row["scenario"]:
                        found = sc
            if found is None:
                raise TrackError(f"scenario {row['scenario']!r} of the results is neither built in "
                                 f"nor in a known suite; track cannot rebuild its problem") from None
            _SCENARIOS[key] = found
    return _SCENARIOS[key]


def _row(base: dict, controller: str, level: float, pseed: int, ex=None, **kw) -> dict[str, Any]:
    row = {**base, "controller": controller, "level": float(level), "perturbation_seed": int(pseed),
           "finished_at": now_iso(), **kw}
    if ex is not None:
        dev = ex.deviation_m
        row.update(reached=ex.reached, collided=ex.collided, first_collision_s=ex.first_collision_s,
                   mean_deviation_m=float(dev.mean()), p95_deviation_m=float(np.percentile(dev, 95)),
                   max_deviation_m=float(dev.max()), duration_s=ex.duration_s)
    return row


def _execute(robot: str, problem, v, controller: str, pert, pseed: int, cfg: TrackConfig, replanner,
             row: dict):
    """(execution, perturbation factors, extra row fields) of one run."""
    if robot == "car":
        from .track_car import execute, make_controller
        plant = pert.sample(pseed)
        if controller == "replan":
            return _replan_run(problem, v, row, cfg, replanner, _car_world(problem, plant)), plant.factors, {}
        return execute(problem, v.states, v.actions, plant, make_controller(controller)), plant.factors, {}
    from .track_ant import AntWorld, execute_open_loop
    factors = pert.factors(pseed)
    world = AntWorld(problem, factors)
    if controller == "replan":
        return _replan_run(problem, v, row, cfg, replanner,
                           lambda s, _states, acts: world.run(s, acts)), factors, {}
    return execute_open_loop(problem, v.states, v.actions, world), factors, {}


def _car_world(problem, plant):
    """The perturbed car executing each replanned segment with the tracker."""
    from .track_car import make_controller

    controller = make_controller(DEFAULT_CAR_TRACKER)

    def run(state, states, actions):
        controller.reset(states[: len(actions) + 1], actions, plant.delay_steps)
        out = [np.asarray(state, dtype=np.float64)]
        for t in range(len(actions)):
            out.append(plant.step(out[-1], controller.action(t, out[-1], plant.pending)))
            if not problem.is_valid(out[-1][None])[0]:
                return np.asarray(out), True
        return np.asarray(out), False
    return run


def _replan_run(problem, v, row, cfg: TrackConfig, replanner, world_run):
    from planners.base import PlanResult
    from planners.online import OnlineConfig, OnlineExecutor

    from .track_ant import summarise

    budget = cfg.replan_budget_s or float(row.get("time_limit_s") or 120.0)
    trial = json.loads(row.get("params") or "{}")
    kw, params = replan_settings(row["robot"], cfg, trial)
    planner = replanner.planner(row["planner"], params)
    retries = retry_settings(row["robot"], cfg, params)
    first = PlanResult(True, v.states, v.actions)
    keep = {"keep_margin_m": float(params.get("margin", 0.0))} if kw.get("keep_s") else {}
    ex = OnlineExecutor(planner, OnlineConfig(budget_s=budget, **kw, **keep),
                        retry=[replanner.planner(row["planner"], p) for p in retries])
    res = ex.run(problem, int(row["seed"]), world_run, first_plan=first)
    settings = {"budget_s": budget, **{k: v for k, v in kw.items() if v},
                **{f"replan.{k}": v for k, v in _changed(params, trial).items()}}
    if retries:
        settings["retry"] = [_changed(p, params) for p in retries]
    out = summarise(problem, v.states, res.states, res.collided,
                    {"replans": res.replans, "failed_replans": res.failed_replans,
                     "rescued_replans": res.rescued, "kept_plans": res.kept, "stop": res.stop,
                     "planning_s": res.planning_s, "plans": res.plans,
                     "settings": json.dumps(settings, sort_keys=True)})
    return out


# --- videos ----------------------------------------------------------------------------------
def _render_env(robot: str, scenario):
    from ditree_envs.maze import builtin_map_path

    from .trials import env_class
    cls = env_class(robot)
    mode = "rgb_array" if robot == "car" else "top_down"
    if scenario.split in ("test", "validation") and scenario.map_path is None:
        env = cls(scenario=scenario.name, render_mode=mode)
    else:
        env = cls(maze_map=scenario.map_path or builtin_map_path(scenario.map_name),
                  start_cell=scenario.start_cell, start_heading_deg=scenario.start_heading_deg,
                  goal_cell=scenario.goal_cell, render_mode=mode)
    return env


def _fit(img: np.ndarray, size: int) -> np.ndarray:
    """The image scaled so that its longer side is at most ``size`` pixels."""
    from PIL import Image

    scale = size / max(img.shape[:2])
    if scale >= 1:
        return img
    w, h = max(1, round(img.shape[1] * scale)), max(1, round(img.shape[0] * scale))
    return np.asarray(Image.fromarray(img).resize((w, h), Image.Resampling.LANCZOS))


def _pixels(maze, shape, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h, w = maze.shape
    ppm = shape[1] / (w * maze.cell_size)
    xc, yc = maze.half_extent
    cols = np.clip(((xy[:, 0] + xc) * ppm).astype(int), 0, shape[1] - 1)
    rows = np.clip(((yc - xy[:, 1]) * ppm).astype(int), 0, shape[0] - 1)
    return rows, cols


def _mark(img: np.ndarray, rows, cols, color, r: int) -> None:
    for dr in range(-r, r + 1):
        for dc in range(-r, r + 1):
            img[np.clip(rows + dr, 0, img.shape[0] - 1), np.clip(cols + dc, 0, img.shape[1] - 1)] = color


def video_frames(robot: str, scenario, problem, planned: np.ndarray, executed: np.ndarray,
                 replans: list[tuple[int, np.ndarray]] | None = None) -> list[np.ndarray]:
    """Frames of an execution from the env's own rendering, the planned path (blue) and the
    executed trail (orange) drawn on it; with ``replans`` (``(step, states)`` of each plan of an
    online run) the first plan pale and the plan being executed blue."""
    env = _render_env(robot, scenario)
    try:
        env.reset(seed=0)
        stride = max(1, int(math.ceil(len(executed) / MAX_FRAMES)))
        idx = list(range(0, len(executed), stride))
        if idx[-1] != len(executed) - 1:
            idx.append(len(executed) - 1)
        frames = []
        pxy = problem.robot.position(planned)
        exy = problem.robot.position(executed)
        for i in idx:
            env.unwrapped.set_state(executed[i])
            img = np.array(env.render(), dtype=np.uint8)
            r = max(1, img.shape[1] // 400)
            current = [s for step, s in (replans or []) if step <= i]
            if len(current) > 1:
                _mark(img, *_pixels(problem.maze, img.shape, pxy), (170, 190, 235), r)
                cxy = problem.robot.position(current[-1])
                _mark(img, *_pixels(problem.maze, img.shape, cxy), (40, 90, 220), r)
            else:
                _mark(img, *_pixels(problem.maze, img.shape, pxy), (40, 90, 220), r)
            _mark(img, *_pixels(problem.maze, img.shape, exy[: i + 1]), (240, 140, 20), r)
            frames.append(_fit(img, MAX_VIDEO_PX))
        return frames
    finally:
        env.close()


def write_video(frames: list[np.ndarray], path: Path, fps: float) -> Path:
    """An MP4 where an encoder is installed (imageio's ffmpeg plugin), else a GIF; returns the
    file written."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    # a poster frame (the last one) for pages that show a still with a link
    Image.fromarray(frames[-1]).save(path.with_suffix(".png"), optimize=True)
    try:
        import imageio.v3 as iio
        import imageio_ffmpeg  # noqa: F401
        mp4 = path.with_suffix(".mp4")
        iio.imwrite(mp4, np.stack(frames), fps=fps, codec="libx264", macro_block_size=1)
        return mp4
    except ImportError:
        pass
    gif = path.with_suffix(".gif")
    images = [Image.fromarray(f).quantize(colors=48, method=Image.Quantize.MEDIANCUT) for f in frames]
    images[0].save(gif, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0,
                   optimize=True)
    return gif


# --- the command -----------------------------------------------------------------------------
def run_tracking(cfg: TrackConfig, echo: bool = True) -> dict[str, int]:
    """Execute the solved trials of ``cfg.dir``; returns counts (runs done, skipped, not reproduced)."""
    directory = Path(cfg.dir)
    robot, solved = solved_trials(directory)
    _load_recorded_plugins(directory)
    controllers = resolve_controllers(robot, cfg.controllers, cfg.replan)
    try:
        base_pert = perturbation_for(robot, cfg.perturb)
        perts = {lvl: base_pert.scaled(lvl) for lvl in cfg.levels}
    except ValueError as exc:
        raise TrackError(str(exc)) from None
    if cfg.perturbations < 1:
        raise TrackError(f"--perturbations must be at least 1, got {cfg.perturbations}")
    if cfg.planners:
        solved = [r for r in solved if r["planner"] in cfg.planners]
    if cfg.scenarios:
        solved = [r for r in solved if r["scenario"] in cfg.scenarios]
    if cfg.trials is not None:
        solved = [r for r in solved if int(r["trial"]) < cfg.trials]
    if not solved:
        raise TrackError("no solved trial matches the --planners / --scenarios / --trials filters")
    solved.sort(key=lambda r: (int(r["trial"]), r["scenario"], r["planner"]))
    counts = {"runs": 0, "skipped": 0, "not_reproduced": 0, "recorded": 0, "re-planned": 0}
    videos: dict[tuple, int] = {}
    replanner = _Replanner()
    if "replan" in controllers:
        from planners.online import OnlineConfig
        for row in {r["planner"]: r for r in solved}.values():  # a bad setting fails before any trial
            kw, params = replan_settings(robot, cfg, json.loads(row.get("params") or "{}"))
            name = row["planner"]
            checks = [(f"replanning {name} (--replan-param: {_items(cfg.replan_params) or 'none'})", params)]
            checks += [(f"retrying {name}'s replans (--replan-retry: {_items(_changed(p, params))})", p)
                       for p in retry_settings(robot, cfg, params)]
            for what, p in checks:  # a bad OnlineConfig setting fails on the first, named after it
                try:
                    OnlineConfig(**kw)
                    replanner.planner(name, p)
                except (TypeError, ValueError) as exc:
                    raise TrackError(f"{what}: {exc}") from None
    with ResultStore(directory, TRACK_FILE, TRACK_COLUMNS, track_key) as store:
        for r in store.rows_read:
            if r.get("video"):
                k = (r["planner"], r["controller"], r["level"])
                videos[k] = videos.get(k, 0) + 1
        for row in solved:
            base = {"robot": robot, "planner": row["planner"], "scenario": row["scenario"],
                    "trial": int(row["trial"])}
            todo = [(c, lvl, perturbation_seed(row["scenario"], int(row["trial"]), i))
                    for lvl in cfg.levels for i in range(cfg.perturbations) for c in controllers]
            todo = [t for t in todo if track_key(_row(base, *t)) not in store.done]
            counts["skipped"] += len(controllers) * len(cfg.levels) * cfg.perturbations - len(todo)
            if not todo:
                continue
            problem, v, why, source = replanner.path(row, directory)
            counts[source] += 1
            if why:
                counts["not_reproduced"] += 1
                for c, lvl, pseed in todo:
                    store.append(_row(base, c, lvl, pseed, reproduced=False, path_source=source,
                                      error=why))
                if echo:
                    print(f"track: {row['planner']} {row['scenario']} trial {row['trial']}: {why}",
                          file=sys.stderr)
                continue
            for c, lvl, pseed in todo:
                ex, factors, extra = _execute(robot, problem, v, c, perts[lvl], pseed, cfg, replanner, row)
                fields = {"reproduced": True, "path_source": source, "planned_duration_s": v.path_duration_s,
                          "perturbation": json.dumps({k: round(f, 6) for k, f in factors.items()},
                                                     sort_keys=True)}
                if "replans" in ex.extra:
                    fields.update({k: ex.extra[k] for k in ("replans", "failed_replans", "rescued_replans",
                                                            "kept_plans", "stop", "planning_s",
                                                            "settings")})
                vk = (row["planner"], c, format_value(float(lvl)))
                if cfg.video and videos.get(vk, 0) < cfg.video_limit:
                    stem = artefact_stem(row["planner"], row["scenario"], int(row["trial"]))
                    name = f"videos/{stem}_{c}_L{format_value(float(lvl))}_{pseed}"
                    frames = video_frames(robot, _scenario_of(row, directory), problem, v.states,
                                          ex.states, ex.extra.get("plans"))
                    stride = max(1, int(math.ceil(len(ex.states) / MAX_FRAMES)))
                    fps = min(25.0, 1.0 / (problem.dt * stride))
                    written = write_video(frames, directory / name, fps=fps)
                    fields["video"] = str(written.relative_to(directory))
                    videos[vk] = videos.get(vk, 0) + 1
                store.append(_row(base, c, lvl, pseed, ex, **fields))
                counts["runs"] += 1
            if echo:
                print(f"track: {row['planner']} {row['scenario']} trial {row['trial']}: {len(todo)} run(s)",
                      file=sys.stderr)
    return counts


# --- reading and reporting -------------------------------------------------------------------
def load_tracking(directory: str | Path):
    """``DIR/tracking.csv`` as a typed DataFrame (None when there is none)."""
    import pandas as pd

    path = Path(directory) / TRACK_FILE
    if not path.is_file():
        return None
    scan = scan_results(path.read_bytes(), track_key)
    df = pd.DataFrame(scan.rows, columns=scan.header or TRACK_COLUMNS)
    for c in ("level", "first_collision_s", "mean_deviation_m", "p95_deviation_m", "max_deviation_m",
              "duration_s", "planned_duration_s", "replans", "failed_replans",
              "rescued_replans", "kept_plans", "planning_s"):
        df[c] = pd.to_numeric(df[c], errors="coerce") if c in df else np.nan  # an older file lacks some
    for c in ("reached", "collided", "reproduced"):
        df[c] = df[c].map({"True": True, "False": False, True: True, False: False})
    return df


def tracking_table(df) -> tuple[list[str], list[list[str]]]:
    """Headers and rows: one per (planner, controller, level)."""
    headers = ["robot", "planner", "controller", "level", "runs", "reached", "collided",
               "mean dev. [m]", "median max dev. [m]", "p95 max dev. [m]", "worst max dev. [m]",
               "mean time to collision [s]", "median replans", "median planning [s]", "not reproduced"]
    rows = []
    for (robot, planner, controller, level), g in df.groupby(["robot", "planner", "controller", "level"],
                                                              sort=False):
        ok = g[g["reproduced"] == True]  # noqa: E712
        n = len(ok)
        k = int((ok["reached"] == True).sum())  # noqa: E712
        col = int((ok["collided"] == True).sum())  # noqa: E712
        md = ok["max_deviation_m"].dropna()
        fc = ok["first_collision_s"].dropna()
        rows.append([robot, planner, controller, format_value(float(level)), str(n),
                     f"{k}/{n} ({100 * k / n:.0f} %)" if n else "-", str(col),
                     f"{ok['mean_deviation_m'].mean():.3f}" if n else "-",
                     f"{md.median():.3f}" if len(md) else "-",
                     f"{np.percentile(md, 95):.3f}" if len(md) else "-",
                     f"{md.max():.3f}" if len(md) else "-",
                     f"{fc.mean():.2f}" if len(fc) else "-",
                     *(f"{ok[c].median():.{p}f}" if ok[c].notna().any() else "-"
                       for c, p in (("replans", 0), ("planning_s", 2))),
                     str(int((g["reproduced"] == False).sum()))])  # noqa: E712
    return headers, rows


def tracking_sections(directory: str | Path) -> list:
    """The report's sections on ``tracking.csv`` (none when the folder has no such file)."""
    from .report import Section, Table

    df = load_tracking(directory)
    if df is None or df.empty:
        return []
    headers, rows = tracking_table(df)
    source = df["path_source"].fillna("") if "path_source" in df else None
    recorded = int((source == "recorded").sum()) if source is not None else 0
    how = ("the path that run recorded (paths/), re-simulated and validated" if recorded == len(df) else
           "its recorded path (paths/) where run kept one, else re-planned (same seed, parameters "
           "and budget)" if recorded else "re-planned (same seed, parameters and budget)")
    note = (f"Every solved trial: {how}, then executed on seeded "
            "perturbed robots; the same perturbations for every planner and controller. Deviation: "
            "distance from the executed position to the planned path, per run (mean, max), then "
            "over runs. Execution stops at the goal, the first collision or the time limit.")
    sections = [Section("Execution on perturbed robots (ditree-bench track)", note,
                        table=Table(headers, rows, text_columns=3))]
    vids = df[df["video"].fillna("") != ""]
    if len(vids):
        gallery, movies = [], []
        for _, v in vids.iterrows():
            caption = (f"{v['planner']} {v['scenario']} #{v['trial']} {v['controller']} "
                       f"L{format_value(float(v['level']))}: "
                       f"{'reached' if v['reached'] else ('collided' if v['collided'] else 'not reached')}")
            video = str(v["video"])
            if video.endswith(".gif"):  # an image: shown as it is
                gallery.append((video, caption))
            else:  # a movie: its poster frame, and the file listed
                gallery.append((str(Path(video).with_suffix(".png")), caption))
                movies.append(video)
        text = "Planned path blue, executed trail orange (GIFs play in the page)."
        if movies:
            text += " Movies (the images are their last frames): " + ", ".join(movies)
        sections.append(Section("Execution videos", text, gallery=gallery, terminal=False, level=3))
    return sections


# --- command line ----------------------------------------------------------------------------
def add_track_parser(sub) -> None:
    """The ``track`` subcommand's arguments (called by :mod:`benchmarks.cli`)."""
    p = sub.add_parser("track", help="execute the solved paths of a results folder on perturbed robots",
                       description="Plan every solved trial of DIR again (same seed and parameters, "
                       "checked against the recorded path), execute it on seeded perturbed robots "
                       "and append the runs to DIR/tracking.csv (resumable); see docs/execution.md.")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--controllers", action="append", metavar="LIST",
                   help="car: open-loop, tracker (= mpc), mpc, pure-pursuit, replan; ant: open-loop, "
                        "replan (default: car open-loop,tracker; ant open-loop)")
    p.add_argument("--levels", default="1", metavar="LIST",
                   help="perturbation levels, multiples of the default perturbation (default 1; 0 = "
                        "the nominal robot)")
    p.add_argument("--perturb", action="append", metavar="KEY=VALUE", default=[],
                   help="change one magnitude of the level-1 perturbation (car: mass, yaw_inertia, "
                        "tyre_stiffness, friction, motor_gain, delay_s, noise_xy_m, noise_psi_rad, "
                        "noise_v_mps; ant: friction, mass); repeatable")
    p.add_argument("--perturbations", type=int, default=1, metavar="N",
                   help="perturbed robots per trial and level (default 1)")
    p.add_argument("--planners", action="append", metavar="LIST", help="only these planners' trials")
    p.add_argument("--scenarios", action="append", metavar="LIST", help="only these scenarios")
    p.add_argument("--trials", type=int, metavar="N", help="only trials 0..N-1 of each scenario")
    p.add_argument("--replan", action="store_true",
                   help="also run the online (receding-horizon) executor, controller 'replan'")
    p.add_argument("--execute-s", type=float, metavar="S",
                   help="seconds of each plan executed before replanning (default: car 2, ant 0.25)")
    p.add_argument("--replan-budget", type=float, metavar="S",
                   help="planning time of a whole replanning run (default: the trial's time limit)")
    p.add_argument("--replan-deviation", type=float, metavar="M",
                   help="replan only when the robot is more than M metres from its plan after a "
                        "segment (default and 0: after every segment)")
    p.add_argument("--local-goal", type=float, metavar="M",
                   help="each replan aims at the first point of the first plan M metres from the "
                        "robot, not at the goal (default: ant 4, car 0 = the goal)")
    p.add_argument("--plan-budget", type=float, metavar="S",
                   help="planning time of one replan at most (default: ant 2; car 0 = what is left "
                        "of --replan-budget)")
    p.add_argument("--keep", type=float, metavar="S", dest="keep_s",
                   help="after a segment, keep the rest of the plan, run again from the reached state "
                        "on the planner's model, while it is valid with the replans' margin, reaches "
                        "its goal and has at least S seconds left, instead of replanning (default "
                        "and 0: replan after every segment)")
    p.add_argument("--keep-tolerance", type=float, metavar="M",
                   help="with --keep, how near a kept plan must come to the local goal it was made for "
                        "(default and 0: into the goal disc)")
    p.add_argument("--retry-budget", type=float, metavar="S",
                   help="planning time of each --replan-retry at most (default and 0: as --plan-budget)")
    p.add_argument("--replan-param", action="append", metavar="KEY=VALUE", default=[],
                   help="a planner parameter of the replans (VALUE parsed as JSON), e.g. margin=0.3, "
                        "over the trial's and the robot's replan defaults (ant: margin=0.3); the "
                        "first plan stays the trial's; repeatable")
    p.add_argument("--replan-retry", action="append", metavar="KEY=VALUE[,KEY=VALUE]", default=None,
                   help="when a replan finds no plan, plan again at once from the same state with "
                        "these planner parameters over the replans' (e.g. margin=0); repeatable, "
                        "one retry each, in order; 'none' for no retries (default: none)")
    p.add_argument("--video", action="store_true",
                   help="write MP4s (GIFs without an encoder) of the first runs per planner x "
                        "controller x level under DIR/videos/")
    p.add_argument("--video-limit", type=int, default=2, metavar="N", help="videos per planner x "
                   "controller x level (default 2)")
    p.add_argument("--no-report", action="store_true", help="do not rewrite DIR's report afterwards")


#: Splits ``KEY=VALUE,KEY=VALUE`` at the commas that start another ``KEY=`` (a JSON list's do not).
_RUNG = re.compile(r",(?=\s*[A-Za-z_][\w.]*=)")


def _list(values) -> list[str]:
    return [x.strip() for v in values or [] for x in v.split(",") if x.strip()]


def _key_values(items: list[str], flag: str, example: str, parse) -> dict[str, Any]:
    """``KEY=VALUE`` options as a dict, each VALUE through ``parse`` (whose ValueError means: not
    a number); a TrackError names the bad item."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise TrackError(f"{flag} {item!r}: expected KEY=VALUE, e.g. {example}")
        try:
            out[key.strip()] = parse(value)
        except ValueError:
            raise TrackError(f"{flag} {item!r}: {value!r} is not a number") from None
    return out


def config_from_args(args) -> TrackConfig:
    """A :class:`TrackConfig` from the parsed ``track`` arguments (a TrackError for bad values)."""
    from .cli import param_value

    perturb = _key_values(args.perturb, "--perturb", "mass=0.1", float)
    try:
        levels = [float(x) for x in _list([args.levels])]
    except ValueError:
        raise TrackError(f"--levels {args.levels!r}: expected numbers, e.g. 0,1") from None
    if not levels or any(not (math.isfinite(x) and x >= 0) for x in levels):
        raise TrackError(f"--levels {args.levels!r}: levels must be numbers >= 0")
    if args.execute_s is not None and not (math.isfinite(args.execute_s) and args.execute_s > 0):
        raise TrackError(f"--execute-s must be > 0 seconds, got {args.execute_s:g}")
    if args.replan_budget is not None and not (math.isfinite(args.replan_budget) and args.replan_budget > 0):
        raise TrackError(f"--replan-budget must be > 0 seconds, got {args.replan_budget:g}")
    for flag, value, unit in (("--replan-deviation", args.replan_deviation, "metres"),
                              ("--local-goal", args.local_goal, "metres"),
                              ("--plan-budget", args.plan_budget, "seconds"),
                              ("--retry-budget", args.retry_budget, "seconds"),
                              ("--keep", args.keep_s, "seconds"),
                              ("--keep-tolerance", args.keep_tolerance, "metres")):
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise TrackError(f"{flag} must be >= 0 {unit} (0: off), got {value:g}")
    replan_params = _key_values(args.replan_param, "--replan-param", "margin=0.3", param_value)
    retry_params = None if args.replan_retry is None else [
        _key_values(_RUNG.split(item), "--replan-retry", "margin=0", param_value)
        for item in args.replan_retry if item.strip().lower() != "none"]
    d = Path(args.dir)
    if not (d / "results.csv").is_file():
        raise TrackError(f"no results.csv in {d}")
    return TrackConfig(dir=d, controllers=_list(args.controllers) or None, levels=levels,
                       perturb=perturb, perturbations=args.perturbations,
                       planners=_list(args.planners) or None, scenarios=_list(args.scenarios) or None,
                       trials=args.trials, replan=args.replan, execute_s=args.execute_s,
                       replan_budget_s=args.replan_budget, replan_deviation_m=args.replan_deviation,
                       local_goal_m=args.local_goal, plan_budget_s=args.plan_budget,
                       retry_budget_s=args.retry_budget, keep_s=args.keep_s,
                       keep_tolerance_m=args.keep_tolerance,
                       replan_params=replan_params, retry_params=retry_params, video=args.video,
                       video_limit=args.video_limit)


def cmd_track(args) -> int:
    """``ditree-bench track``: run, then print the table (and rewrite the report)."""
    cfg = config_from_args(args)
    counts = run_tracking(cfg)
    print(f"track: {counts['runs']} run(s) executed, {counts['skipped']} already in "
          f"{cfg.dir / TRACK_FILE}; paths: {counts['recorded']} recorded by run, {counts['re-planned']} "
          f"planned again; {counts['not_reproduced']} trial(s) not reproduced", file=sys.stderr)
    from .report import Report
    report = Report("ditree-bench track: " + cfg.dir.name, tracking_sections(cfg.dir), {})
    print(report.markdown(terminal=True))
    if not args.no_report:
        from .report import write_report
        write_report(cfg.dir, echo=False)
    return 0
