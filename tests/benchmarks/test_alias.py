"""``benchmarks.ditree_alias``: every built-in planner under the names ``<planner>-b/-c/-d``, the
same class with the same per-robot defaults, so that settings of one planner run side by side."""

from __future__ import annotations

import pytest

import benchmarks.ditree_alias as alias
from planners.base import make_planner
from planners.builtin import BUILTIN


def test_every_builtin_planner_has_its_aliases():
    for name in BUILTIN:
        for suffix in alias.SUFFIXES:
            original, other = make_planner(name), make_planner(f"{name}-{suffix}")
            assert type(other) is type(original)


def test_an_alias_takes_the_planners_robot_defaults_and_the_users_settings():
    original, other = make_planner("ditree-sst"), make_planner("ditree-sst-b", uniform_share=0.5)
    a, b = original._resolve(original.cfg, "car"), other._resolve(other.cfg, "car")
    assert a.optimise_share == b.optimise_share == 0.25   # the car's default, under ditree-sst
    assert (a.uniform_share, b.uniform_share) == (1.0, 0.5)
    d, e = make_planner("ditree"), make_planner("ditree-c")
    assert d._resolve(d.cfg, "ant") == e._resolve(e.cfg, "ant")


def test_an_alias_refuses_what_its_planner_refuses():
    with pytest.raises((TypeError, ValueError)):
        make_planner("sst-b", no_such_setting=1)
