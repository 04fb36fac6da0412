"""What every robot's perturbation (for executing plans on a robot that is not the model) shares.

A perturbation is a frozen dataclass of magnitudes; :class:`Magnitudes` gives it the option
parsing, the scaling by a level and the seeded draw of relative factors, so the car's
(:mod:`ditree_envs.car.perturbed`) and the ant's (:mod:`benchmarks.track_ant`) agree on them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import ClassVar

import numpy as np


class Magnitudes:
    """Mixin for a frozen dataclass of perturbation magnitudes (its fields)."""

    #: The robot's name in error messages.
    ROBOT: ClassVar[str] = "robot"

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_options(cls, options: dict[str, float]):
        """The default perturbation with ``options`` changed; an unknown key raises a ValueError
        naming it and the known ones."""
        unknown = [k for k in options if k not in cls.keys()]
        if unknown:
            raise ValueError(f"unknown {cls.ROBOT} perturbation key(s) {', '.join(unknown)}; known: "
                             f"{', '.join(cls.keys())}")
        return cls(**{k: float(v) for k, v in options.items()})

    def scaled(self, level: float):
        """Every magnitude times ``level`` (0: the nominal robot)."""
        if not (np.isfinite(level) and level >= 0):
            raise ValueError(f"perturbation level must be >= 0, got {level}")
        return type(self)(**{k: getattr(self, k) * level for k in self.keys()})

    def draw_factors(self, rng: np.random.Generator, keys: Iterable[str]) -> dict[str, float]:
        """Per key (in order, from ``rng``) a factor uniform in ``[1 - a, 1 + a]`` for its
        magnitude ``a``; exactly 1 where ``a`` is 0 (no draw)."""
        out = {}
        for k in keys:
            a = getattr(self, k)
            out[k] = float(rng.uniform(1.0 - a, 1.0 + a)) if a > 0 else 1.0
        return out
