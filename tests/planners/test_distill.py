"""The one-step student (:class:`OneStepNet`) and its distillation (:mod:`planners.learning.distill`)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from planners.learning.checkpoint import (  # noqa: E402
    Checkpoint,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from planners.learning.config import ModelConfig  # noqa: E402
from planners.learning.distill import Rollouts, fit, main, student_config  # noqa: E402
from planners.learning.model import OneStepNet, build_network  # noqa: E402
from planners.learning.policy import FlowPolicy  # noqa: E402
from planners.learning.sampler import default_checkpoint  # noqa: E402


@pytest.fixture(scope="module")
def teacher():
    torch.set_num_threads(1)
    return load_checkpoint(default_checkpoint("car"), robot="car")


@pytest.fixture(scope="module")
def synthetic(teacher):
    """Rows whose 'teacher' chunk is a fixed function of the condition and the map."""
    cfg = teacher.model_config
    rng = np.random.default_rng(0)
    n = 3000
    x = rng.standard_normal((n, cfg.horizon, cfg.action_dim)).astype(np.float32)
    maps = (rng.random((n, cfg.map_size, cfg.map_size)) < 0.3).astype(np.uint8)
    cond = rng.standard_normal((n, cfg.cond_dim)).astype(np.float32)
    ramp = np.linspace(-1, 1, cfg.horizon, dtype=np.float32)[None, :, None]
    x1 = np.tanh(cond[:, :1, None] * ramp + maps[:, :1, :1].astype(np.float32) - 0.3 + 0.05 * x)
    return Rollouts(x, maps, cond, x1.astype(np.float32))


def test_a_one_step_network_lands_on_its_prediction_whatever_t(teacher):
    cfg = student_config(teacher.model_config)
    assert cfg.architecture == "one-step" and isinstance(build_network(cfg), OneStepNet)
    net = OneStepNet(cfg).eval()
    x = torch.randn(3, cfg.horizon, cfg.action_dim)
    m, c = torch.randn(3, cfg.map_size, cfg.map_size), torch.randn(3, cfg.cond_dim)
    with torch.no_grad():
        v0, v1 = net(x, torch.zeros(3), m, c), net(x, torch.ones(3), m, c)
    assert v0.shape == x.shape
    torch.testing.assert_close(v0, v1)
    # far fewer weights than the flow model it replaces
    teacher_params = sum(t.numel() for t in teacher.state_dict.values())
    assert sum(p.numel() for p in net.parameters()) < teacher_params / 4


def test_fitting_learns_the_teachers_function(teacher, synthetic):
    cfg = student_config(teacher.model_config)
    model, record = fit(synthetic, cfg, minutes=2.0, head_steps=16, head_weight=4.0, batch=256,
                        max_steps=300, log=lambda *_: None)
    first, last = record["history"][0][3], record["history"][-1][3]
    assert record["steps"] == 300 and record["held_out_rows"] == 150
    baseline = float(np.mean(synthetic.x1 ** 2))  # predicting zeros
    assert last < 0.5 * baseline and last <= first, (first, last, baseline)


def test_a_student_checkpoint_plans_through_its_graph_and_agrees_with_torch(tmp_path, teacher):
    cfg = student_config(teacher.model_config)
    net = OneStepNet(cfg)
    ckpt = Checkpoint(robot="car", model_config=cfg, normalization=teacher.normalization,
                      state_dict=net.state_dict(), dataset_id=teacher.dataset_id, training={})
    path = save_checkpoint(ckpt, tmp_path / "student.pt", graph=True)
    graph = FlowPolicy.from_checkpoint(path, robot="car", backend="graph")
    eager = FlowPolicy.from_checkpoint(path, robot="car", backend="torch")
    assert graph.cfg.architecture == "one-step" and graph.backend == "graph"
    rng = np.random.default_rng(3)
    obs = {"local_map": (rng.random((5, cfg.map_size, cfg.map_size)) < 0.3).astype(np.float32),
           "robot_obs": rng.normal(size=(5, 3)), "prev_action": rng.normal(size=(5, 2)),
           "rel_goal": rng.normal(size=(5, 2)) * 3}
    noise = rng.standard_normal((5, cfg.horizon, cfg.action_dim))
    np.testing.assert_allclose(graph.predict_action(obs, noise=noise), eager.predict_action(obs, noise=noise),
                               atol=1e-4)
    with pytest.raises(ValueError, match="euler_steps must be 1"):
        FlowPolicy.from_checkpoint(path, robot="car", euler_steps=4)
    from planners import make_planner

    with pytest.raises(ValueError, match="euler_steps must be 1"):
        make_planner("ditree", checkpoint=str(path), euler_steps=2)._backbone("car")


def test_an_unknown_architecture_is_a_clear_error(tmp_path, teacher):
    with pytest.raises(ValueError, match="unknown architecture 'transformer'"):
        ModelConfig(architecture="transformer")
    payload = Checkpoint(robot="car", model_config=teacher.model_config, normalization=teacher.normalization,
                         state_dict=teacher.state_dict, dataset_id="", training={}).to_payload()
    payload["model_config"]["architecture"] = "transformer"
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="unreadable model_config.*transformer"):
        load_checkpoint(tmp_path / "bad.pt")


def test_distillation_refuses_maps_outside_the_training_seeds(tmp_path):
    with pytest.raises(ValueError, match="outside the training range"):
        main(["car", "--out", str(tmp_path / "s.pt"), "--seed", "1000", "--maps", "2"])
    assert not (tmp_path / "s.pt").exists()


def test_the_shipped_student_is_the_default_while_it_is_the_student_of_the_shipped_flow(monkeypatch):
    from planners import make_planner
    from planners.learning import sampler

    student = sampler.load_shipped("car")
    assert student.cfg.architecture == "one-step" and student.backend == "graph"
    assert sampler.teacher_sha256(student) == sampler._file_sha256(default_checkpoint("car", "flow"))
    assert make_planner("ditree").policy("car").cfg.architecture == "one-step"
    assert make_planner("ditree", checkpoint="flow").policy("car").cfg.architecture == "unet"
    dp = make_planner("dp", checkpoint="student")
    assert dp._sampler("car").policy.cfg.architecture == "one-step"
    # a flow policy retrained (or re-shipped) after the student: the student is stale
    monkeypatch.setattr(sampler, "_file_sha256", lambda path: "0" * 64)
    monkeypatch.setattr(sampler, "_WARNED", set())
    with pytest.warns(RuntimeWarning, match="distilled from other weights than carmaze.pt"):
        policy = sampler.load_shipped("car")
    assert policy.cfg.architecture == "unet"
    with pytest.raises(ValueError, match="'fastest' is not a file \\(or one of flow, student, "
                                         "flow-onemaze, student-onemaze\\)"):
        make_planner("ditree", checkpoint="fastest")


def test_the_one_maze_policies_stay_shipped_under_their_names():
    from planners import make_planner
    from planners.learning import sampler

    flow = make_planner("ditree", checkpoint="flow-onemaze").policy("car")
    student = make_planner("ditree", checkpoint="student-onemaze").policy("car")
    assert flow.cfg.architecture == "unet" and flow.backend == "graph"
    assert flow.checkpoint.dataset_id == "ditree/carmaze-train-expert-v0"
    assert student.cfg.architecture == "one-step" and student.backend == "graph"
    # each student is the student of its own teacher
    assert sampler.teacher_sha256(student) == sampler._file_sha256(default_checkpoint("car", "flow-onemaze"))
    default = sampler.load_shipped("car")
    assert sampler.teacher_sha256(default) == sampler._file_sha256(default_checkpoint("car", "flow"))
    assert sampler.teacher_sha256(default) != sampler.teacher_sha256(student)
    dp = make_planner("dp", checkpoint="student-onemaze")
    assert dp._sampler("car").policy.cfg.architecture == "one-step"
    with pytest.raises(CheckpointError, match="no 'flow-onemaze' policy ships for robot 'ant' "
                                              "\\(it ships: flow, student\\)"):
        default_checkpoint("ant", "flow-onemaze")
    with pytest.raises(ValueError, match="unknown shipped checkpoint kind 'fastest'"):
        default_checkpoint("car", "fastest")


def test_collection_records_the_teachers_network_calls(tmp_path):
    from ditree_envs.scenarios import read_scenario_file
    from planners.learning.distill import collect

    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "open.csv").write_text(
        "\n".join(["1,1,1,1,1,1,1,1,1,1"] + ["1,0,0,0,0,0,0,0,0,1"] * 3 + ["1,1,1,1,1,1,1,1,1,1"]) + "\n")
    f = tmp_path / "s.csv"
    f.write_text("scenario_name,maze_name,start_row,start_col,start_deg,goal_row,goal_col\n"
                 "Open,open,2,1,0,2,8\n")
    data = collect(default_checkpoint("car", "flow"), "car", read_scenario_file(f), 2.0, 100_000,
                   log=lambda *_: None)
    assert len(data) > 0 and data.x.shape[1:] == (64, 2) and data.maps.shape[1:] == (20, 20)
    assert data.maps.dtype == np.uint8 and set(np.unique(data.maps)) <= {0, 1}
    assert np.isfinite(data.x1).all() and not np.allclose(data.x1, data.x)  # the teacher moved them
