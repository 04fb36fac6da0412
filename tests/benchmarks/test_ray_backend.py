"""The Ray backend's cluster side without a cluster: the address check, the per-node check, the
``host`` label of a Ray row, and the CLI's clean error for an address nobody answers at."""

from __future__ import annotations

import dataclasses
import socket
from pathlib import Path

import pytest

from benchmarks.cli import main
from benchmarks.ray_backend import RayBackendError, _files_needed, check_address, check_node, node_label
from benchmarks.runner import BenchConfig, run_benchmark
from benchmarks.store import read_results
from benchmarks.trials import TrialSpec
from ditree_envs.scenarios import read_scenario_file

TOY_PLUGIN = str(Path(__file__).with_name("test_harness.py").resolve())


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spec(scenario, **kw) -> TrialSpec:
    return TrialSpec(robot="car", planner="toy-straight", scenario=scenario, trial=0, seed=1, budget_s=1.0,
                     grace_s=1.0, **kw)


def test_an_address_nobody_answers_at_fails_at_once():
    port = _closed_port()
    with pytest.raises(RayBackendError, match="nothing answers"):
        check_address(f"ray://127.0.0.1:{port}", timeout_s=1.0)
    check_address(None)  # no address: a local Ray is started, nothing to check


def test_a_listening_client_address_passes():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        check_address(f"ray://127.0.0.1:{s.getsockname()[1]}", timeout_s=1.0)


def test_the_loopback_rewrite_is_explained():
    pytest.importorskip("ray")
    from ray._private.services import canonicalize_bootstrap_address
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        address = f"127.0.0.1:{s.getsockname()[1]}"
        if canonicalize_bootstrap_address(address) == address:
            pytest.skip("this Ray keeps loopback addresses as they are")
        with pytest.raises(RayBackendError, match="replaces a loopback address"):
            check_address(address, timeout_s=1.0)


def test_cli_reports_an_unreachable_cluster_without_a_results_folder(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    code = None
    try:
        main(["run", "--robot", "car", "--planners", "rrt", "--scenarios", "Race", "--trials", "1",
              "--backend", "ray", "--address", f"ray://127.0.0.1:{_closed_port()}", "--out", str(out)])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert "nothing answers" in capsys.readouterr().err
    assert not out.exists()


def test_node_check_lists_missing_maps_and_plugins(tmp_path, scenario_file):
    scenario = read_scenario_file(scenario_file)[0]
    gone = dataclasses.replace(scenario, name="Gone", map_path=str(tmp_path / "gone.csv"))
    specs = [_spec(scenario), _spec(gone, plugins=(str(tmp_path / "plugin.py"), "a.module"))]
    need = _files_needed(specs)
    assert need == sorted([scenario.map_path, str(tmp_path / "gone.csv"), str(tmp_path / "plugin.py")])
    report = check_node(need)
    assert report["hostname"] == socket.gethostname()
    assert report["missing"] == sorted([str(tmp_path / "gone.csv"), str(tmp_path / "plugin.py")])


def test_node_label_names_machine_and_node():
    assert node_label("vm", "9a2f4da3df3a87bd29d99e4be529bfd669f1c0e3") == "vm (ray node 9a2f4da3df3a)"


def test_ray_rows_name_their_node_and_a_node_without_the_maps_is_refused(tmp_path, scenario_file):
    ray = pytest.importorskip("ray")
    from benchmarks.ray_backend import check_nodes
    ray.init(num_cpus=1, include_dashboard=False, _node_ip_address="127.0.0.1",
             object_store_memory=100 * 2**20, logging_level="ERROR")
    try:
        scenario = read_scenario_file(scenario_file)[0]
        gone = dataclasses.replace(scenario, name="Gone", map_path=str(tmp_path / "gone.csv"))
        with pytest.raises(RayBackendError, match="1 file.*gone.csv"):
            check_nodes(ray, [_spec(gone)])
        cfg = BenchConfig(robot="car", planners=["toy-straight"], scenarios=[scenario], trials=1,
                          time_limit_s=2.0, out_dir=tmp_path / "out", workers=1, backend="ray",
                          plugins=(TOY_PLUGIN,))
        assert run_benchmark(cfg, progress=False) == {"solved": 1}
        node = ray.get_runtime_context().get_node_id()
    finally:
        ray.shutdown()
    (row,) = read_results(tmp_path / "out")
    assert row["host"] == node_label(socket.gethostname(), node)
