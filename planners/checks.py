"""Checks of a planner's tunables at construction, so that a bad value fails once, when the
planner is built (the harness's probe), and not in every trial.

:func:`check_params` checks every field of a config dataclass against its annotation (a float
must be a finite number, an int a whole number, a bool a bool, a str a str; ``X | None`` also
takes None) and the fields named in a table of ranges.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

import numpy as np

#: ``field -> (low, high)``, both inclusive, None for no bound.
Ranges = dict[str, tuple[float | None, float | None]]


def _kinds(hint: Any) -> tuple[set[type], bool]:
    """The scalar types a hint allows (of float, int, bool, str) and whether it allows None."""
    args = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
    return {a for a in args if a in (float, int, bool, str)}, type(None) in args


def _type_error(hint: Any, value: Any) -> str | None:
    """Why ``value`` does not fit the annotation ``hint``, or None when it does."""
    kinds, optional = _kinds(hint)
    if value is None:
        return None if optional or not kinds else "a value, not None"
    if not kinds:
        return None  # a type this module does not check
    is_bool = isinstance(value, (bool, np.bool_))
    if bool in kinds and is_bool:
        return None
    if float in kinds and not is_bool and isinstance(value, (int, float, np.integer, np.floating)):
        return None if math.isfinite(value) else "a finite number"
    if int in kinds and not is_bool and isinstance(value, (int, np.integer)):
        return None
    if str in kinds and isinstance(value, str):
        return None
    names = {float: "a number", int: "a whole number", bool: "true or false", str: "a string"}
    return " or ".join(names[k] for k in (float, int, bool, str) if k in kinds)


def check_params(cfg: Any, ranges: Ranges | None = None) -> None:
    """Raise a ValueError naming the field if any field of the dataclass ``cfg`` has a value of
    the wrong type, is NaN or infinite where a float is declared, or lies outside ``ranges``."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        why = _type_error(hints[f.name], value)
        if why is not None:
            raise ValueError(f"{f.name} must be {why}, got {value!r}")
        lo, hi = (ranges or {}).get(f.name, (None, None))
        if value is None or isinstance(value, (bool, str)):
            continue
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            want = (f"in [{lo:g}, {hi:g}]" if lo is not None and hi is not None
                    else f">= {lo:g}" if lo is not None else f"<= {hi:g}")
            raise ValueError(f"{f.name} must be {want}, got {value!r}")


#: The shipped policies a learned planner's ``checkpoint`` may name instead of a path.
SHIPPED_POLICIES = ("flow", "student")


def policy_names() -> tuple[str, ...]:
    """Every name a learned planner's ``checkpoint`` may give instead of a path: the shipped
    ``SHIPPED_POLICIES`` and the ``named_checkpoints`` of every registered robot (whether the
    robot planned for ships that one is checked when the policy loads)."""
    from ditree_envs.robots import get_robot, robot_names

    named = [n for r in robot_names() for n in get_robot(r).named_checkpoints]
    return tuple(dict.fromkeys((*SHIPPED_POLICIES, *named)))


def check_file(cfg: Any, name: str, names: tuple[str, ...] = ()) -> None:
    """Raise a ValueError if the path in field ``name`` of ``cfg`` is set but is not a file (an
    empty string means "the default"; the ``names`` are accepted as they are)."""
    from pathlib import Path

    value = getattr(cfg, name)
    if value and value not in names and not Path(value).is_file():
        also = f" (or one of {', '.join(names)})" if names else ""
        raise ValueError(f"{name} {value!r} is not a file{also}")
