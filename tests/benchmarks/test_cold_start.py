"""A trial's cold start: the child imports only what the car's DiTree needs, and the setup marks
that ``python -m benchmarks.cold_start --breakdown`` splits ``cold_setup_s`` with add up."""

from __future__ import annotations

import math
import subprocess
import sys

from benchmarks.cold_start import HEAVY, PHASES, phases
from benchmarks.pool import run_isolated
from benchmarks.trials import expand_trials
from ditree_envs.scenarios import read_scenario_file


def test_the_car_trial_code_imports_no_heavy_package():
    """What a car DiTree trial process imports up to its plan: no torch (the shipped ONNX graph),
    no CasADi, matplotlib, MuJoCo, pandas or OMPL, not the results store or analysis, and, where
    the C kernels are built, neither numba nor scipy."""
    from ditree_envs import kernels

    heavy = HEAVY + ("benchmarks.analysis", "benchmarks.store")
    if kernels.BACKEND == "c":
        heavy += ("numba", "scipy")
    code = ("import sys\n"
            "import benchmarks.cli, benchmarks.trial_process\n"
            "from benchmarks.trials import make_problem\n"
            "from ditree_envs.scenarios import get_scenario\n"
            "from planners.base import make_planner, prepare_planner\n"
            "import planners.rrt_uniform\n"
            "p = make_problem('car', get_scenario('ValSmall', 'car'), 0)\n"
            "prepare_planner(make_planner('ditree'), p)\n"
            f"heavy = {heavy!r}\n"
            "print(' '.join(m for m in heavy if m in sys.modules) or 'none')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "none"


def test_the_breakdown_phases_add_up_to_cold_setup(scenario_file):
    """One rrt-uniform trial through the real supervisor: every phase is measured, none negative,
    and together they are the cold setup (spawn to plan start)."""
    specs = expand_trials("car", ["rrt-uniform"], read_scenario_file(scenario_file), 1, 10.0)
    outcomes = []
    run_isolated(specs, 1, lambda spec, outcome: outcomes.append(outcome))
    (outcome,) = outcomes
    assert outcome["kind"] == "result", outcome.get("error")
    split = phases(outcome)
    parts = [split[label] for label, _ in PHASES]
    assert all(math.isfinite(v) and v >= 0 for v in parts), split
    assert math.isclose(sum(parts), outcome["cold_setup_s"], abs_tol=1e-6)
    assert math.isclose(split["cold"], split["cold_setup"] + split["tts"])
    assert not set(HEAVY) & set(outcome["modules"])


def test_phases_of_a_failed_trial_are_nan():
    split = phases({"kind": "error", "spawned_monotonic": 1.0, "setup_marks": {"entered": 1.25}})
    assert split["spawn"] == 0.25
    assert math.isnan(split["problem"]) and math.isnan(split["cold"])
