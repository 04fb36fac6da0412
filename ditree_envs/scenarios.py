"""The paper's scenario tables: 15 test scenarios, 3 validation scenarios, and the training maze.

Scenarios are stored as the paper's CSV files (``scenario_name, maze_name, start_row, start_col,
[start_deg,] goal_row, goal_col``) and exposed under the short names used in the env ids
(``Warehouse1``, ``XL3``, ``ValSmall``, ...).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .maze import MapError, Maze, builtin_map_names, builtin_map_path, read_csv_rows

TRAIN_MAP = "D4RL_large"

#: CSV scenario name -> the short name used in env ids, the paper's table and the benchmark.
PAPER_NAMES: dict[str, str] = {
    "Race Track": "Race",
    "boxes": "Warehouse1",
    "boxes2": "Warehouse2",
    "boxes3": "Warehouse3",
    "narrow": "Corridor",
    "random huge easy": "Huge1",
    "random huge medium": "Huge2",
    "random huge medium2": "Huge3",
    "random large2": "Large1",
    "random large3": "Large2",
    "random xlarge easy": "XL1",
    "random xlarge2": "XL2",
    "random xlarge3": "XL3",
    "shapes": "Smiley1",
    "shapes2": "Smiley2",
    "val_maze_small": "ValSmall",
    "val_maze_large": "ValLarge",
    "val_maze_xlarge": "ValXL",
}

#: The order in which the paper's table lists the test scenarios.
TEST_ORDER = ["Race", "Warehouse1", "Warehouse2", "Warehouse3", "Corridor", "Huge1", "Huge2",
              "Huge3", "Large1", "Large2", "XL1", "XL2", "XL3", "Smiley1", "Smiley2"]
VALIDATION_ORDER = ["ValSmall", "ValLarge", "ValXL"]


@dataclass(frozen=True)
class Scenario:
    """One planning query on a map: start cell and heading, goal cell."""

    name: str
    map_name: str
    start_cell: tuple[int, int]
    goal_cell: tuple[int, int]
    start_heading_deg: float = 0.0
    split: str = "custom"
    map_path: str | None = None  # a user's own map file; None for the built-in maps

    def maze(self, cell_size: float = 1.0) -> Maze:
        """The scenario's map at the given cell size, with start and goal checked to be free."""
        source = self.map_path or builtin_map_path(self.map_name)
        maze = Maze.load(source, cell_size=cell_size, name=self.map_name)
        maze.check_free_cell(self.start_cell, f"scenario {self.name}: start")
        maze.check_free_cell(self.goal_cell, f"scenario {self.name}: goal")
        return maze


def _scenario_dir() -> Path:
    return Path(str(resources.files("ditree_envs") / "assets" / "scenarios"))


def check_map_name(name: str, where: str) -> str:
    """A scenario's ``maze_name``: a plain file stem, so that it can only name ``<name>.csv`` in
    the maps folder or a built-in map (no absolute paths, no ``..``, no path separators)."""
    bad = (not name or name.startswith(".") or "\0" in name
           or any(sep in name for sep in ("/", "\\", os.sep, os.altsep or "/")))
    if bad:
        raise MapError(f"{where}: maze_name {name!r} is not a map name (a map is named by its "
                       f"file stem, without folders or '..': maps/<maze_name>.csv or a built-in map)")
    return name


def read_scenario_file(path: str | Path, split: str = "custom",
                       maps_dir: str | Path | None = None) -> list[Scenario]:
    """Read a scenario table in the paper's CSV format.

    Args:
        path: the CSV file; ``start_deg`` is optional (the ant files have none).
        split: label stored with each scenario ("test", "validation", "custom").
        maps_dir: folder holding ``<maze_name>.csv``; None means ``maps/`` beside the file when
            that folder holds the map, else the built-in map of that name.

    Raises:
        MapError: naming the file and line: a binary file, missing columns, a row with more or
            fewer fields than the header, a bad number, a duplicate ``scenario_name``, or a
            ``maze_name`` that is not a map in the maps folder nor a built-in one.
    """
    path = Path(path)
    if not path.is_file():
        raise MapError(f"scenario file not found: {path}")
    lines = read_csv_rows(path, "scenario file")
    header = [h.strip() for h in lines[0]] if lines else []
    need = {"scenario_name", "maze_name", "start_row", "start_col", "goal_row", "goal_col"}
    if not need <= set(header) or len(lines) < 2:
        raise MapError(f"{path}: a scenario table needs the columns {sorted(need)} "
                       f"(and optionally start_deg) and at least one row")
    local_dir = Path(maps_dir) if maps_dir else path.parent / "maps"
    builtin = set(builtin_map_names())
    out: list[Scenario] = []
    seen: dict[str, int] = {}
    for line, fields in enumerate(lines[1:], start=2):
        where = f"{path}, line {line}"
        if not any(v.strip() for v in fields):
            continue
        if len(fields) != len(header):
            raise MapError(f"{where}: {len(fields)} fields, but the header has {len(header)} "
                           f"({', '.join(header)})")
        row = dict(zip(header, (v.strip() for v in fields)))
        try:
            start = (int(row["start_row"]), int(row["start_col"]))
            goal = (int(row["goal_row"]), int(row["goal_col"]))
            deg = float(row.get("start_deg") or 0.0)
        except ValueError as exc:
            raise MapError(f"{where}: {exc}") from None
        if not math.isfinite(deg):
            raise MapError(f"{where}: start_deg must be finite, got {deg}")
        name = PAPER_NAMES.get(row["scenario_name"], row["scenario_name"])
        if not name:
            raise MapError(f"{where}: empty scenario_name")
        if name in seen:
            raise MapError(f"{where}: duplicate scenario_name {name!r} (first on line {seen[name]}); "
                           f"results are keyed by name, so each scenario needs its own")
        seen[name] = line
        map_name = check_map_name(row["maze_name"], where)
        candidate = local_dir / f"{map_name}.csv"
        if candidate.is_file():
            map_path: str | None = str(candidate)
        elif maps_dir is None and map_name in builtin:
            map_path = None
        else:
            raise MapError(f"{where}: map {map_name!r} is neither {candidate} nor a built-in map "
                           f"({', '.join(sorted(builtin))})")
        out.append(Scenario(name, map_name, start, goal, deg, split, map_path))
    return out


def _builtin(robot: str) -> dict[str, Scenario]:
    table: dict[str, Scenario] = {}
    for split in ("test", "validation"):
        f = _scenario_dir() / f"{split}_scenarios_{robot}.csv"
        for sc in read_scenario_file(f, split=split):
            table[sc.name] = sc
    return table


def scenarios(robot: str = "car") -> dict[str, Scenario]:
    """All built-in scenarios for ``robot`` (a registered robot: ``"car"``, ``"ant"``, ``"point"``),
    keyed by short name. A robot plans on the tables its registry entry names
    (:attr:`~ditree_envs.robots.RobotSpec.scenario_tables`, by default its own)."""
    from .robots import get_robot  # the registry imports the robots' specs, which import this module

    spec = get_robot(robot)  # an unknown name lists the registered robots
    table = spec.scenario_tables or spec.name
    if not (_scenario_dir() / f"test_scenarios_{table}.csv").is_file():
        raise ValueError(f"robot {robot!r} has no built-in scenario tables "
                         f"(assets/scenarios/test_scenarios_{table}.csv); use a scenario file")
    return _builtin(table)


def get_scenario(name: str, robot: str = "car") -> Scenario:
    """Look up a built-in scenario by short name (``"Warehouse1"``) or CSV name (``"boxes"``)."""
    table = scenarios(robot)
    key = PAPER_NAMES.get(name, name)
    if key not in table:
        raise KeyError(f"unknown scenario {name!r}; known: {', '.join(TEST_ORDER + VALIDATION_ORDER)}")
    return table[key]


def scenario_split(split: str, robot: str = "car") -> list[Scenario]:
    """The built-in scenarios of one split ("test" or "validation") in the paper's table order."""
    order = {"test": TEST_ORDER, "validation": VALIDATION_ORDER}
    if split not in order:
        raise ValueError(f"unknown split {split!r}; choose 'test' or 'validation'")
    t = scenarios(robot)
    return [t[n] for n in order[split]]
