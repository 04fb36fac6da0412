"""Fixed out-of-distribution suites: generator parameters and seeds shipped as data.

A suite is a small JSON file in ``ditree_envs/assets/suites/`` (``ood-car-200.json``,
``ood-ant-50.json``) that names a robot, a batch seed from the OOD range (:data:`OOD_SEEDS`), the
families, the count and the other arguments of :func:`~ditree_envs.procedural.generate_batch`,
and the SHA-256 of what those give (:func:`content_hash`). Loading a suite regenerates its maps
and scenarios in memory (about 1.3 s for 200 car maps), checks the hash, so that a change to the
generators cannot silently change a suite, and writes the files once into a cache folder named
by the hash (:func:`cache_root`), atomically, since the benchmark's trial processes read maps
from files. Scenario ``i`` of suite ``S`` is named ``S.<family>-<i:04d>`` (``ood-car-200.maze-0000``):
unique, stable, and a plain file-name token for plots and exported logs.

Suites are for reporting only, never for choosing settings: :func:`ood_scenario_names` spots
them (and any map generated from an OOD seed) so that tuning tools can refuse them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

from .maze import MapError
from .scenarios import Scenario, read_scenario_file

#: Batch seeds reserved for the OOD suites, [low, high) (docs/procedural.md, "Seeds").
OOD_SEEDS = (10_000, 20_000)
#: What ``--scenarios ood`` means: the suite of the robot being run.
OOD_ALIAS = "ood"
#: Environment variable that overrides where regenerated suites are written.
CACHE_ENV = "DITREE_SUITE_CACHE"
#: The keys a suite file has (``description`` is free text).
SUITE_KEYS = frozenset({"name", "version", "description", "robot", "seed", "count", "families",
                        "size", "sides", "density", "min_distance", "sha256"})
_GENERATED_MAP = re.compile(r"^(?P<family>[a-z]+)-s(?P<seed>\d+)-(?P<index>\d+)$")
_STALE_S = 3600.0


class SuiteError(MapError):
    """A suite that cannot be loaded as shipped; the message names the suite and why."""


@dataclass(frozen=True)
class SuiteSpec:
    """One suite file: the arguments of ``generate_batch`` and the hash of what they give."""

    name: str
    version: int
    robot: str
    seed: int
    count: int
    families: tuple[str, ...]
    sides: tuple[int, int]
    size: tuple[int, int] | None = None
    density: float | None = None
    min_distance: int | None = None
    sha256: str = ""
    description: str = ""

    def generator_args(self) -> dict:
        """Keyword arguments of :func:`~ditree_envs.procedural.generate_batch`."""
        return {"families": list(self.families), "count": self.count, "seed": self.seed,
                "size": self.size, "density": self.density, "robot": self.robot,
                "min_distance": self.min_distance}


def suite_dir() -> Path:
    """The folder of the shipped suite files."""
    return Path(str(resources.files("ditree_envs") / "assets" / "suites"))


def suite_names() -> list[str]:
    """Names of the shipped suites, sorted."""
    return sorted(p.stem for p in suite_dir().glob("*.json"))


def suites_for(robot: str) -> list[str]:
    """Names of the shipped suites of ``robot``."""
    return [n for n in suite_names() if read_spec(n).robot == robot]


def default_suite(robot: str) -> str:
    """The suite ``--scenarios ood`` runs for ``robot``: its one shipped suite."""
    names = suites_for(robot)
    if len(names) != 1:
        shown = ", ".join(names) or "none"
        raise SuiteError(f"'{OOD_ALIAS}' needs exactly one suite for the {robot}, found: {shown}; "
                         f"name one (known suites: {', '.join(suite_names())})")
    return names[0]


def read_spec(suite: str | os.PathLike) -> SuiteSpec:
    """A suite's spec, by shipped name (``"ood-car-200"``) or path to a suite JSON file.

    Raises:
        SuiteError: an unknown name (listing the known ones), or a file that is not a suite.
    """
    path = Path(suite)
    if path.suffix != ".json":
        path = suite_dir() / f"{suite}.json"
        if not path.is_file():
            raise SuiteError(f"unknown suite {str(suite)!r}; known suites: {', '.join(suite_names())}")
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SuiteError(f"suite file {path}: cannot read it as JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise SuiteError(f"suite file {path}: expected a JSON object")
    unknown, missing = set(raw) - SUITE_KEYS, {"name", "version", "robot", "seed", "count",
                                                "families", "sides", "sha256"} - set(raw)
    if unknown or missing:
        raise SuiteError(f"suite file {path}: unknown keys {sorted(unknown)}, missing keys "
                         f"{sorted(missing)}; a suite has {sorted(SUITE_KEYS)}")
    try:
        spec = SuiteSpec(
            name=str(raw["name"]), version=int(raw["version"]), robot=str(raw["robot"]),
            seed=int(raw["seed"]), count=int(raw["count"]),
            families=tuple(str(f) for f in raw["families"]),
            sides=tuple(int(v) for v in raw["sides"]),
            size=None if raw.get("size") is None else tuple(int(v) for v in raw["size"]),
            density=None if raw.get("density") is None else float(raw["density"]),
            min_distance=None if raw.get("min_distance") is None else int(raw["min_distance"]),
            sha256=str(raw["sha256"]), description=str(raw.get("description", "")))
    except (TypeError, ValueError) as exc:
        raise SuiteError(f"suite file {path}: bad value: {exc}") from None
    if spec.name != path.stem:
        raise SuiteError(f"suite file {path}: its name {spec.name!r} must be its file stem {path.stem!r}")
    if not OOD_SEEDS[0] <= spec.seed < OOD_SEEDS[1]:
        raise SuiteError(f"suite {spec.name}: seed {spec.seed} is outside the OOD range "
                         f"[{OOD_SEEDS[0]}, {OOD_SEEDS[1]}) that docs/procedural.md reserves for suites")
    return spec


def _batch_name(spec: SuiteSpec, index: int, family: str) -> str:
    return f"{spec.name}.{family}-{index:04d}"


def content_hash(maps, rows) -> str:
    """SHA-256 of a batch's maps (name and grid in the paper's format) and scenario rows, in order."""
    from .procedural import grid_csv

    h = hashlib.sha256()
    for maze, _ in maps:
        h.update(f"map {maze.name}\n".encode())
        h.update(grid_csv(maze.grid).encode())
    for row in rows:
        h.update(("scenario " + ",".join(str(v) for v in row.as_csv()) + "\n").encode())
    return h.hexdigest()


def generate_suite(spec: SuiteSpec):
    """``(maps, rows, sha256)`` of the suite, regenerated from its spec."""
    from .procedural import DEFAULT_SIDES, generate_batch

    if spec.size is None and tuple(spec.sides) != tuple(DEFAULT_SIDES):
        raise SuiteError(f"suite {spec.name} (version {spec.version}) was made with sides drawn from "
                         f"{spec.sides[0]}-{spec.sides[1]}, but the generators now draw from "
                         f"{DEFAULT_SIDES[0]}-{DEFAULT_SIDES[1]}; bump the suite version")
    maps, rows = generate_batch(**spec.generator_args())
    return maps, rows, content_hash(maps, rows)


def cache_root() -> Path:
    """Where regenerated suites are written: ``$DITREE_SUITE_CACHE``, else
    ``$XDG_CACHE_HOME/ditree/suites`` (``~/.cache/ditree/suites``)."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ditree" / "suites"


def _clear_stale(root: Path) -> None:
    """Remove hidden staging folders older than an hour (left by a killed load)."""
    for p in root.glob(".*.tmp"):
        try:
            if p.is_dir() and time.time() - p.stat().st_mtime > _STALE_S:
                shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


def _write_cache(folder: Path, maps, rows) -> None:
    """Write the suite's files into ``folder`` at once (a rename), unless another process did."""
    from .procedural import GenerationError, write_batch

    if (folder / "scenarios.csv").is_file():
        return
    try:
        write_batch(folder, maps, rows)
    except (GenerationError, OSError):
        if not (folder / "scenarios.csv").is_file():  # not a concurrent writer that got there first
            raise


def load_suite(suite: str | os.PathLike, cache_dir: str | os.PathLike | None = None) -> list[Scenario]:
    """The scenarios of a suite, by name or suite-file path, with their maps in the cache.

    Args:
        suite: a shipped suite's name (:func:`suite_names`) or the path of a suite JSON file.
        cache_dir: where the maps go (default :func:`cache_root`); the suite's folder in it is
            named by its content hash and written at once, so a kill leaves no partial suite.

    Raises:
        SuiteError: an unknown suite, a bad suite file, or maps and scenarios that no longer hash
            to the suite's ``sha256`` (the generators changed: bump the suite version).
    """
    spec = read_spec(suite)
    maps, rows, digest = generate_suite(spec)
    if digest != spec.sha256:
        raise SuiteError(
            f"suite {spec.name} (version {spec.version}): the regenerated maps and scenarios hash to "
            f"{digest[:16]}..., not the {spec.sha256[:16]}... its file records: the generators (or "
            f"numpy/scipy) changed what seed {spec.seed} gives. Results would not be comparable with "
            f"earlier runs of this suite: bump the suite version (and its sha256) in "
            f"ditree_envs/assets/suites/{spec.name}.json instead of reusing the name silently")
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    folder = root / f"{spec.name}-v{spec.version}-{digest[:16]}"
    try:
        root.mkdir(parents=True, exist_ok=True)
        _clear_stale(root)
        _write_cache(folder, maps, rows)
    except OSError as exc:
        raise SuiteError(f"suite {spec.name}: cannot write its maps into {root}: "
                         f"{exc.strerror or exc}; set ${CACHE_ENV} to a writable folder") from None
    table = read_scenario_file(folder / "scenarios.csv", split="ood", maps_dir=folder / "maps")
    if len(table) != len(maps):
        raise SuiteError(f"suite {spec.name}: the cache {folder} holds {len(table)} scenarios, not "
                         f"{len(maps)}; remove that folder and load again")
    return [replace(sc, name=_batch_name(spec, i, s.family))
            for i, (sc, (_, s)) in enumerate(zip(table, maps))]


def suite_reference(name: str) -> str | None:
    """The suite ``name`` refers to: ``ood`` itself, a suite's name, or the suite of a
    ``<suite>.<scenario>`` name; None if it names no suite."""
    known = suite_names()
    if name == OOD_ALIAS or name in known:
        return name
    head = name.split(".", 1)[0]
    return head if "." in name and head in known else None


def suite_scenarios(name: str, robot: str, cache_dir: str | os.PathLike | None = None,
                    loaded: dict[str, list[Scenario]] | None = None) -> list[Scenario]:
    """The scenarios ``name`` selects: all of a suite (``ood`` = the robot's suite, or a suite's
    name), or one (``<suite>.<scenario>``). ``loaded`` caches suites across calls.

    Raises:
        SuiteError: no suite by that name, a suite of another robot, or no such scenario in it.
    """
    ref = suite_reference(name)
    if ref is None:
        raise SuiteError(f"{name!r} names no suite; known suites: {OOD_ALIAS} (the robot's), "
                         f"{', '.join(suite_names())}")
    suite = default_suite(robot) if ref == OOD_ALIAS else ref
    spec = read_spec(suite)
    if spec.robot != robot:
        raise SuiteError(f"suite {suite} is for the {spec.robot}; run it with --robot {spec.robot} "
                         f"(the {robot}'s suites: {', '.join(suites_for(robot)) or 'none'})")
    loaded = {} if loaded is None else loaded
    if suite not in loaded:
        loaded[suite] = load_suite(suite, cache_dir)
    table = loaded[suite]
    if name in (OOD_ALIAS, suite):
        return list(table)
    by_name = {sc.name: sc for sc in table}
    if name not in by_name:
        raise SuiteError(f"suite {suite} has no scenario {name!r}; its scenarios are "
                         f"{table[0].name} ... {table[-1].name} (<suite>.<family>-<index>)")
    return [by_name[name]]


def ood_scenario_names(table: list[Scenario]) -> list[str]:
    """Names of the scenarios in ``table`` that belong to an OOD suite: named after a suite, or on
    a map generated from a seed in :data:`OOD_SEEDS` (``<family>-s<seed>-<index>``)."""
    known = set(suite_names())
    out = []
    for sc in table:
        m = _GENERATED_MAP.match(sc.map_name)
        on_ood_map = m is not None and OOD_SEEDS[0] <= int(m["seed"]) < OOD_SEEDS[1]
        if on_ood_map or sc.name.split(".", 1)[0] in known or sc.split == "ood":
            out.append(sc.name)
    return out
