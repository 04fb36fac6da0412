"""The OOD suites shipped as data: they load, regenerate identically, are checked against their
hash, resolve from ``ditree-bench run --scenarios ood`` and are refused for tuning."""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from benchmarks import cli, tune_baselines
from ditree_envs import suites
from ditree_envs.procedural import FAMILIES, generate_batch, write_batch
from ditree_envs.suites import SuiteError, load_suite, read_spec

ROOT = Path(__file__).resolve().parents[2]


def _folder_hash(folder: Path) -> str:
    """SHA-256 over the relative paths and bytes of every file under ``folder``."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("suite-cache")


@pytest.fixture(scope="module")
def car_suite(cache):
    return load_suite("ood-car-200", cache_dir=cache)


@pytest.fixture(scope="module")
def ant_suite(cache):
    pytest.importorskip("mujoco")
    return load_suite("ood-ant-50", cache_dir=cache)


def _families(table) -> Counter:
    return Counter(re.fullmatch(r"[\w-]+?\.([a-z]+)-\d{4}", sc.name)[1] for sc in table)


def test_the_car_suite_has_200_scenarios_of_every_family_with_unique_names(car_suite):
    assert len(car_suite) == 200
    assert _families(car_suite) == {f: 40 for f in FAMILIES}
    names = [sc.name for sc in car_suite]
    assert len(set(names)) == 200
    assert names[:2] == ["ood-car-200.maze-0000", "ood-car-200.rooms-0001"]
    assert all(sc.split == "ood" and Path(sc.map_path).is_file() for sc in car_suite)
    assert all(re.fullmatch(r"[\w.-]+", n) for n in names)  # a plain token for plots and logs


def test_the_ant_suite_has_50_scenarios_of_every_family(ant_suite):
    assert len(ant_suite) == 50
    assert _families(ant_suite) == {f: 10 for f in FAMILIES}
    assert len({sc.name for sc in ant_suite}) == 50
    assert read_spec("ood-ant-50").robot == "ant"


def test_suite_seeds_are_in_the_ood_range_and_documented():
    doc = (ROOT / "docs" / "procedural.md").read_text()
    seeds = []
    for name in suites.suite_names():
        spec = read_spec(name)
        assert suites.OOD_SEEDS[0] <= spec.seed < suites.OOD_SEEDS[1]
        assert f"`{name}`" in doc and f"{spec.seed:,}" in doc, name
        seeds.append(spec.seed)
    assert len(set(seeds)) == len(seeds)


def test_a_suite_regenerates_byte_identical_files_in_another_process(car_suite, tmp_path):
    folder = Path(car_suite[0].map_path).parents[1]
    code = ("import sys; from pathlib import Path; from ditree_envs.suites import load_suite; "
            "print(Path(load_suite('ood-car-200', cache_dir=sys.argv[1])[0].map_path).parents[1])")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    other = Path(out.stdout.strip())
    assert other.parent == tmp_path and other.name == folder.name
    assert _folder_hash(other) == _folder_hash(folder)


def test_loading_again_reuses_the_cached_folder(car_suite, cache, monkeypatch):
    written = []
    monkeypatch.setattr("ditree_envs.procedural.write_batch", lambda *a, **k: written.append(a))
    again = load_suite("ood-car-200", cache_dir=cache)
    assert again == car_suite and not written


def _small_spec(tmp_path: Path, **change) -> Path:
    raw = {"name": "ood-tiny", "version": 3, "robot": "car", "seed": 10000, "count": 5,
           "families": list(FAMILIES), "sides": [12, 31], "sha256": "0" * 64, **change}
    path = tmp_path / f"{raw['name']}.json"
    path.write_text(json.dumps(raw))
    return path


def test_a_hash_mismatch_names_the_suite_and_says_to_bump_its_version(tmp_path):
    path = _small_spec(tmp_path)
    with pytest.raises(SuiteError, match=r"suite ood-tiny \(version 3\).*bump the suite version"):
        load_suite(path, cache_dir=tmp_path / "cache")
    assert not (tmp_path / "cache").exists()  # nothing written for a suite that does not check
    _, _, digest = suites.generate_suite(read_spec(path))
    path = _small_spec(tmp_path, sha256=digest)
    assert [sc.name for sc in load_suite(path, cache_dir=tmp_path / "cache")] == [
        f"ood-tiny.{f}-{i:04d}" for i, f in enumerate(FAMILIES)]


def test_an_unwritable_cache_is_a_clear_error(tmp_path):
    path = _small_spec(tmp_path)
    _, _, digest = suites.generate_suite(read_spec(path))
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(SuiteError, match="cannot write its maps into .*set \\$DITREE_SUITE_CACHE"):
        load_suite(_small_spec(tmp_path, sha256=digest), cache_dir=blocker / "cache")


def test_bad_suite_files_are_refused(tmp_path):
    with pytest.raises(SuiteError, match=r"outside the OOD range \[10000, 20000\)"):
        read_spec(_small_spec(tmp_path, seed=1000))
    with pytest.raises(SuiteError, match=r"unknown keys \['colour'\]"):
        read_spec(_small_spec(tmp_path, colour="red"))
    with pytest.raises(SuiteError, match="must be its file stem"):
        read_spec(_small_spec(tmp_path, name="ood-other").rename(tmp_path / "x.json"))


def test_an_unknown_suite_lists_the_known_ones():
    known = "known suites: ood-ant-50, ood-car-200"
    with pytest.raises(SuiteError, match=f"unknown suite 'ood-car-999'; {known}"):
        read_spec("ood-car-999")


# --- ditree-bench run --scenarios ---------------------------------------------------------------
def _args(scenarios: str | None, scenario_file: str | None = None) -> argparse.Namespace:
    return argparse.Namespace(scenarios=[scenarios] if scenarios else None, scenario_file=scenario_file)


@pytest.fixture
def loaded(monkeypatch, car_suite):
    """The resolver's loads served from the module's car suite (the ant's generated on demand)."""
    real = suites.load_suite

    def load(name, cache_dir=None):
        return car_suite if name == "ood-car-200" else real(name, cache_dir)

    monkeypatch.setattr(suites, "load_suite", load)


def test_ood_resolves_to_the_robot_suite(loaded, car_suite, ant_suite, monkeypatch, cache):
    assert cli._resolve_scenarios(_args("ood"), "car") == car_suite
    assert cli._resolve_scenarios(_args("ood-car-200"), "car") == car_suite
    monkeypatch.setenv(suites.CACHE_ENV, str(cache))
    assert cli._resolve_scenarios(_args("ood"), "ant") == ant_suite


def test_suite_scenarios_can_be_picked_by_name_beside_builtin_ones(loaded):
    got = cli._resolve_scenarios(_args("ood-car-200.maze-0000,ood-car-200.forest-0003,Race"), "car")
    assert [sc.name for sc in got] == ["ood-car-200.maze-0000", "ood-car-200.forest-0003", "Race"]
    cli._check_problems("car", got[:2])  # their problems build from the cached maps


def test_bad_suite_names_are_usage_errors(loaded):
    with pytest.raises(cli.UsageError, match=r"unknown scenario 'ood-car-999'; known: all, validation, "
                                             r"ood \(the robot's suite\), ood-ant-50, ood-car-200, Race"):
        cli._resolve_scenarios(_args("ood-car-999"), "car")
    with pytest.raises(cli.UsageError, match="suite ood-car-200 has no scenario 'ood-car-200.maze-0001'"):
        cli._resolve_scenarios(_args("ood-car-200.maze-0001"), "car")
    with pytest.raises(cli.UsageError, match="suite ood-car-200 is for the car; run it with --robot car"):
        cli._resolve_scenarios(_args("ood-car-200"), "ant")


# --- tuning never sees a suite ------------------------------------------------------------------
class _Started(Exception):
    """Raised where the tuning run would start its worker pool: the checks let it through."""


@pytest.fixture
def no_pool(monkeypatch):
    def refuse(*args, **kwargs):
        raise _Started

    monkeypatch.setattr(tune_baselines.mp, "get_context", refuse)


def test_tuning_refuses_a_suite_by_name(no_pool, capsys):
    for name in ("ood", "ood-car-200", "ood-car-200.maze-0000"):
        with pytest.raises(SystemExit) as exc:
            tune_baselines.main(["rrt", "--scenarios", "ValSmall", name])
        assert exc.value.code == 2
        assert f"['{name}'] name OOD suites; suites are for reporting, never for tuning" in \
            capsys.readouterr().err


def test_tuning_refuses_a_suite_scenario_file_but_not_an_example_batch(no_pool, car_suite, tmp_path, capsys):
    table = Path(car_suite[0].map_path).parents[1] / "scenarios.csv"
    with pytest.raises(SystemExit) as exc:
        tune_baselines.main(["rrt", "--scenario-file", str(table), "--seeds", "1"])
    assert exc.value.code == 2
    assert "belong to an OOD suite (or are on maps generated from the OOD seeds 10000-19999)" in \
        capsys.readouterr().err
    maps, rows = generate_batch(["forest"], count=1, seed=5)
    write_batch(tmp_path / "gen", maps, rows)
    with pytest.raises(_Started):
        tune_baselines.main(["rrt", "--scenario-file", str(tmp_path / "gen" / "scenarios.csv"),
                             "--seeds", "1"])
