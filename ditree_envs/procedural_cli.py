"""``ditree-maps``: generate procedural maps with scenarios, and draw them.

Usage::

    ditree-maps generate --families maze,rooms,warehouse,forest --count 200 --seed 1000 --out gen/
    ditree-maps generate --families mixed --count 8 --seed 3 --size 24x16 --robot ant --out gen-ant/
    ditree-maps show gen/                          # -> gen/contact_sheet.png
    ditree-bench run --scenario-file gen/scenarios.csv --planners rrt-uniform

``generate`` writes ``OUT/maps/<name>.csv`` (the paper's map format), ``OUT/scenarios.csv`` (the
paper's scenario columns, one scenario per map) and ``OUT/maps.csv`` (family, seed, index, size
and density of each map), all at once at the end (see :func:`~ditree_envs.procedural.write_batch`).
Bad input is one ``error:`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from .maze import MapError, Maze
from .procedural import FAMILIES, GenerationError, generate_batch, write_batch
from .scenarios import read_scenario_file


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ditree-maps", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="write maps and a scenario table")
    gen.add_argument("--families", default=",".join(FAMILIES),
                     help="comma-separated families, the count spread over them "
                          f"(default {','.join(FAMILIES)})")
    gen.add_argument("--count", type=int, required=True, help="number of maps (one scenario each)")
    gen.add_argument("--seed", type=int, default=0, help="batch seed; see docs/procedural.md for the ranges")
    gen.add_argument("--size", metavar="WxH", help="map size in cells (default: each side drawn from 12-31)")
    gen.add_argument("--density", type=float, help="family density in [0, 1] (default: drawn per map)")
    gen.add_argument("--min-distance", type=int, metavar="CELLS",
                     help="shortest start-goal path in cells (default: a quarter of the map's perimeter)")
    gen.add_argument("--robot", default="car", choices=("car", "ant"),
                     help="robot whose footprint must fit the start and goal cells (default car)")
    gen.add_argument("--out", required=True, metavar="DIR", help="folder to create (must not exist)")
    show = sub.add_parser("show", help="draw a contact sheet of a generated folder's maps and scenarios")
    show.add_argument("dir", metavar="DIR")
    show.add_argument("--png", metavar="FILE", help="image to write (default DIR/contact_sheet.png)")
    show.add_argument("--limit", type=int, default=48, help="draw at most this many scenarios (default 48)")
    show.add_argument("--columns", type=int, default=8, help="maps per row (default 8)")
    return p


def contact_sheet(scenario_file: str | Path, png: str | Path, limit: int = 48, columns: int = 8) -> int:
    """Draw the maps of a scenario table with each start (triangle and heading) and goal (star).

    Returns:
        How many scenarios were drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = read_scenario_file(scenario_file)[:limit]
    cols = max(1, min(columns, len(table)))
    rows = math.ceil(len(table) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(1.9 * cols, 2.0 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, sc in zip(axes.ravel(), table):
        maze = Maze.load(sc.map_path or sc.map_name, name=sc.map_name)
        h, w = maze.shape
        ax.imshow(maze.grid, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest")
        (sr, scol), (gr, gc) = sc.start_cell, sc.goal_cell
        cell_pt = 1.8 * 72 / max(h, w)  # points per cell: markers scale with the map
        rad = np.radians(sc.start_heading_deg)
        ax.plot(scol, sr, "o", color="tab:blue", ms=0.8 * cell_pt)
        ax.annotate("", xy=(scol + 2.5 * np.cos(rad), sr - 2.5 * np.sin(rad)), xytext=(scol, sr),
                    arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 1.2,
                                "mutation_scale": max(4.0, cell_pt)})
        ax.plot(gc, gr, "*", color="tab:red", ms=1.2 * cell_pt)
        ax.set_title(f"{sc.name}\n{w}x{h}", fontsize=6)
    fig.suptitle("blue dot and arrow: start and its heading; red star: goal", fontsize=7, y=0.995)
    fig.tight_layout(pad=0.3)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return len(table)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "generate":
            families = [f.strip() for f in args.families.split(",") if f.strip()]
            t0 = time.perf_counter()
            maps, rows = generate_batch(families, args.count, args.seed, args.size, args.density,
                                        args.robot, args.min_distance)
            out = write_batch(args.out, maps, rows)
            print(f"wrote {len(maps)} maps and {out / 'scenarios.csv'} in {time.perf_counter() - t0:.2f} s")
        else:
            folder = Path(args.dir)
            table = folder / "scenarios.csv"
            if not table.is_file():
                raise GenerationError(f"{folder} has no scenarios.csv; make one with ditree-maps generate")
            png = Path(args.png) if args.png else folder / "contact_sheet.png"
            n = contact_sheet(table, png, args.limit, args.columns)
            print(f"drew {n} scenarios: {png}")
    except (MapError, OSError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
