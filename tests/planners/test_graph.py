"""The exported inference graph: planning without torch, stale graphs, checkpoint refusals, shipping."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

from planners.learning import graph as graph_mod
from planners.learning import policy as policy_mod
from planners.learning.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from planners.learning.features import robot_features
from planners.learning.model import FlowNet, ModelConfig
from planners.learning.normalization import Normalization
from planners.learning.policy import FlowPolicy
from planners.learning.sampler import default_checkpoint, shipped_robots

torch.set_num_threads(1)


def _checkpoint(seed: int = 0, half: bool = False) -> Checkpoint:
    """A small car network with random (non-zero) weights and plain statistics."""
    cfg = ModelConfig(widths=(16, 32), map_channels=(8, 8, 8), embed_dim=32,
                      cond_dim=robot_features("car").cond_dim)
    torch.manual_seed(seed)
    net = FlowNet(cfg)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    norm = Normalization(np.zeros(2), np.ones(2), np.zeros(3), np.ones(3), [-10, -2], [10, 2])
    sd = {k: (v.half() if half and v.is_floating_point() else v) for k, v in net.state_dict().items()}
    return Checkpoint("car", cfg, norm.to_dict(), sd, dataset_id="test", training={"steps": 0})


def _obs(n: int = 5) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {"local_map": (rng.random((n, 20, 20)) < 0.3).astype(np.float32),
            "robot_obs": rng.normal(size=(n, 3)), "prev_action": rng.normal(size=(n, 2)),
            "rel_goal": rng.normal(size=(n, 2)) * 5}


@pytest.mark.parametrize("half", [False, True])
def test_graph_matches_the_weights(tmp_path, half):
    path = save_checkpoint(_checkpoint(half=half), tmp_path / "p.pt", graph=True)
    assert graph_mod.graph_path(path).is_file()
    g = FlowPolicy.from_checkpoint(path, robot="car", backend="graph")
    t = FlowPolicy.from_checkpoint(path, robot="car", backend="torch")
    assert g.backend == "graph" and g.model is None and g.checkpoint.state_dict is None
    noise = np.random.default_rng(1).standard_normal((5, 64, 2))
    a, b = g.predict_action(_obs(), noise=noise), t.predict_action(_obs(), noise=noise)
    assert np.abs(a - b).max() < 1e-4
    assert np.abs(b).max() > 1e-3  # the network does something, so the comparison means something
    meta = graph_mod.read_graph_metadata(graph_mod.graph_path(path))
    assert meta["weights_sha256"] == graph_mod.file_sha256(path) and meta["robot"] == "car"


def test_stale_or_missing_graph_falls_back_to_torch_and_says_so_once(tmp_path, monkeypatch):
    monkeypatch.setattr(policy_mod, "_WARNED", set())
    path = save_checkpoint(_checkpoint(0), tmp_path / "p.pt", graph=True)
    save_checkpoint(_checkpoint(1), path)  # new weights, the old graph stays beside them
    graph, why = graph_mod.open_graph(path)
    assert graph is None and "stale" in why
    with pytest.warns(RuntimeWarning, match="stale.*torch"):
        p = FlowPolicy.from_checkpoint(path, robot="car")
    assert p.backend != "graph"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the second load of the same file says nothing
        FlowPolicy.from_checkpoint(path, robot="car")
    with pytest.raises(CheckpointError, match="stale"):
        FlowPolicy.from_checkpoint(path, robot="car", backend="graph")
    graph_mod.graph_path(path).unlink()
    with pytest.raises(CheckpointError, match="no inference graph"):
        FlowPolicy.from_checkpoint(path, robot="car", backend="graph")
    from planners.learning import train  # the warning's advice works: --export writes a current graph

    assert train.main(["car", "--export", str(path)]) == 0
    assert FlowPolicy.from_checkpoint(path, robot="car", backend="graph").backend == "graph"


def test_graph_refuses_a_wrong_robot_and_bad_metadata(tmp_path):
    path = save_checkpoint(_checkpoint(), tmp_path / "p.pt", graph=True)
    with pytest.raises(CheckpointError, match="robot 'car', not 'ant'"):
        graph_mod.open_graph(path, robot="ant")
    graph_mod.graph_path(path).write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="not a readable ONNX graph"):
        graph_mod.open_graph(path)


def test_shipped_checkpoints_have_current_graphs():
    for robot in shipped_robots():
        graph, why = graph_mod.open_graph(default_checkpoint(robot), robot=robot)
        assert graph is not None, f"{robot}: {why}; run `ditree-train {robot} --ship-from ...`"


def test_planning_from_the_shipped_graph_never_imports_torch():
    code = ("import sys, numpy as np\n"
            "from benchmarks.runner import make_problem\n"
            "from ditree_envs.scenarios import get_scenario\n"
            "from planners import make_planner\n"
            "p = make_problem('car', get_scenario('Corridor'), 0)\n"
            "pl = make_planner('ditree')\n"
            "pl.prepare(p)\n"
            "r = pl.plan(p, 20.0, 0)\n"
            "print(r.success, r.extra['policy_backend'], 'torch' in sys.modules)\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "graph", "False"]


def test_checkpoint_loader_refusals(tmp_path):
    class Payload:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    torch.save({"format": "ditree-flow-policy", "x": Payload()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="refused: not a plain weights file"):
        load_checkpoint(tmp_path / "evil.pt")
    good = _checkpoint().to_payload()
    torch.save({**good, "normalization": "zeros"}, tmp_path / "s.pt")
    with pytest.raises(CheckpointError, match="normalisation must be a dict"):
        load_checkpoint(tmp_path / "s.pt")
    bad = dict(good["state_dict"])
    name = next(k for k, v in bad.items() if v.is_floating_point())
    bad[name] = bad[name].clone().fill_(float("nan"))
    torch.save({**good, "state_dict": bad}, tmp_path / "n.pt")
    with pytest.raises(CheckpointError, match=f"weight '{name}' holds NaN"):
        load_checkpoint(tmp_path / "n.pt")
    torch.save({**good, "normalization": {**good["normalization"], "action_std": [0.0, 1.0]}},
               tmp_path / "z.pt")
    with pytest.raises(CheckpointError, match="standard deviations must be positive"):
        load_checkpoint(tmp_path / "z.pt")


def test_ship_refuses_to_overwrite_without_force(tmp_path, monkeypatch):
    from planners.learning import train

    src = save_checkpoint(_checkpoint(), tmp_path / "src.pt")
    dst = tmp_path / "pkg" / "carmaze.pt"
    dst.parent.mkdir()
    monkeypatch.setattr(train, "shipped_path", lambda robot: dst)
    assert train.main(["car", "--ship-from", str(src)]) == 0  # nothing there yet
    assert graph_mod.open_graph(dst)[0] is not None
    before = dst.read_bytes()
    other = save_checkpoint(_checkpoint(3), tmp_path / "other.pt")
    with pytest.raises(SystemExit) as e:
        train.main(["car", "--ship-from", str(other)])
    assert e.value.code == 2 and dst.read_bytes() == before
    assert train.main(["car", "--ship-from", str(other), "--force"]) == 0
    assert dst.read_bytes() == other.read_bytes() and graph_mod.open_graph(dst)[0] is not None


def test_train_help_shows_every_default(capsys):
    from planners.learning import train

    with pytest.raises(SystemExit):
        train.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())  # help wraps lines
    for flag, default in (("--steps", "12000"), ("--batch-size", "256"), ("--lr", "0.001"),
                          ("--validate-every", "2000"), ("--checkpoint-every", "500"), ("--seed", "0")):
        assert flag in text
        assert f"(default: {default})" in text, flag
