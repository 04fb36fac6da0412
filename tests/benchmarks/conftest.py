"""Shared fixtures of the harness tests."""

from __future__ import annotations

from pathlib import Path

import pytest

#: A 3-cell-high open corridor, 10 cells long, walled all round.
OPEN_MAP = ["1,1,1,1,1,1,1,1,1,1,1,1"] + ["1,0,0,0,0,0,0,0,0,0,0,1"] * 3 + ["1,1,1,1,1,1,1,1,1,1,1,1"]


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    """A user's scenario table with one scenario, "Open": drive 8 cells straight along OPEN_MAP."""
    d = tmp_path_factory.mktemp("scenarios")
    (d / "maps").mkdir()
    (d / "maps" / "open.csv").write_text("\n".join(OPEN_MAP) + "\n")
    f = d / "mine.csv"
    f.write_text("scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
                 "Open,open,2,1,0,2,9\n")
    return f
