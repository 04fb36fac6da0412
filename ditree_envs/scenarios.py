"""The paper's scenario tables: 15 test scenarios, 3 validation scenarios, and the training maze.

Scenarios are stored as the paper's CSV files (``scenario_name, maze_name, start_row, start_col,
[start_deg,] goal_row, goal_col``) and exposed under the short names used in the env ids
(``Warehouse1``, ``XL3``, ``ValSmall``, ...).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .maze import MapError, Maze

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
        maze = Maze.load(self.map_path or self.map_name, cell_size=cell_size, name=self.map_name)
        maze.check_free_cell(self.start_cell, f"scenario {self.name}: start")
        maze.check_free_cell(self.goal_cell, f"scenario {self.name}: goal")
        return maze


def _scenario_dir() -> Path:
    return Path(str(resources.files("ditree_envs") / "assets" / "scenarios"))


def read_scenario_file(path: str | Path, split: str = "custom",
                       maps_dir: str | Path | None = None) -> list[Scenario]:
    """Read a scenario table in the paper's CSV format.

    Args:
        path: the CSV file; ``start_deg`` is optional (the ant files have none).
        split: label stored with each scenario ("test", "validation", "custom").
        maps_dir: folder holding ``<maze_name>.csv``; None means the built-in maps, or
            ``maps/`` beside the file when that folder holds the map.
    """
    path = Path(path)
    if not path.is_file():
        raise MapError(f"scenario file not found: {path}")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    need = {"scenario_name", "maze_name", "start_row", "start_col", "goal_row", "goal_col"}
    if not rows or not need <= set(k.strip() for k in rows[0]):
        raise MapError(f"{path}: a scenario table needs the columns {sorted(need)} "
                       f"(and optionally start_deg)")
    out = []
    for i, row in enumerate(rows):
        row = {k.strip(): (v or "").strip() for k, v in row.items()}
        try:
            start = (int(row["start_row"]), int(row["start_col"]))
            goal = (int(row["goal_row"]), int(row["goal_col"]))
            deg = float(row.get("start_deg") or 0.0)
        except ValueError as exc:
            raise MapError(f"{path}, row {i + 2}: {exc}") from None
        name = PAPER_NAMES.get(row["scenario_name"], row["scenario_name"])
        map_path = None
        local_dir = Path(maps_dir) if maps_dir else path.parent / "maps"
        candidate = local_dir / f"{row['maze_name']}.csv"
        if candidate.is_file():
            map_path = str(candidate)
        elif maps_dir is not None:
            raise MapError(f"{path}, row {i + 2}: map file {candidate} not found")
        out.append(Scenario(name, row["maze_name"], start, goal, deg, split, map_path))
    return out


def _builtin(robot: str) -> dict[str, Scenario]:
    table: dict[str, Scenario] = {}
    for split in ("test", "validation"):
        f = _scenario_dir() / f"{split}_scenarios_{robot}.csv"
        for sc in read_scenario_file(f, split=split):
            table[sc.name] = sc
    return table


def scenarios(robot: str = "car") -> dict[str, Scenario]:
    """All built-in scenarios for ``robot`` ("car" or "ant"), keyed by short name."""
    if robot not in ("car", "ant"):
        raise ValueError(f"unknown robot {robot!r}; choose 'car' or 'ant'")
    return _builtin(robot)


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
