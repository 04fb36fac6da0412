"""A seeded perturbed car: the one dynamics core of :mod:`.dynamics` with other constants, an
actuation delay and state noise, for executing planned paths on a car that is not the model.

The single-track model is kinematic in yaw (the yaw rate is ``C2 * v * delta``, there is no yaw
rate state and no tyre force), so the physical quantities of a perturbation act on the constants
the model has:

========================  =============================================================
``mass``                  ``M`` (longitudinal acceleration ``fx / M``)
``yaw_inertia``           ``C2`` divided by the factor (a heavier car turns more slowly)
``tyre_stiffness``        ``C1`` (side-slip angle per steering angle)
``friction``              ``CR0`` and ``CR2`` (rolling resistance and drag)
``motor_gain``            ``CM1`` and ``CM2``
``delay_s``               actions reach the car this many seconds late (whole steps)
``noise_xy_m`` ...        Gaussian noise added to x, y, psi and v after every step
========================  =============================================================

Each relative key is a magnitude ``a``: the factor is drawn uniformly from ``[1 - a, 1 + a]``
with the perturbation seed. :meth:`CarPerturbation.scaled` multiplies every magnitude by a level
(0 gives the nominal car, whose steps are :func:`.dynamics.propagate`'s bit for bit).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..perturbation import Magnitudes
from . import dynamics

#: Relative perturbations: key -> the constants it scales, and whether it divides them.
RELATIVE = {
    "mass": (("M",), False),
    "yaw_inertia": (("C2",), True),
    "tyre_stiffness": (("C1",), False),
    "friction": (("CR0", "CR2"), False),
    "motor_gain": (("CM1", "CM2"), False),
}


@dataclass(frozen=True)
class CarPerturbation(Magnitudes):
    """Magnitudes of the perturbations (the defaults are the issue's default level).

    Attributes:
        mass, yaw_inertia, tyre_stiffness, friction, motor_gain: relative magnitudes (0.2 = +-20 %).
        delay_s: actuation delay [s], rounded to whole 0.02 s steps.
        noise_xy_m, noise_psi_rad, noise_v_mps: standard deviations of the noise added to the
            state after each step (a random walk: open-loop errors grow as sqrt(steps)).
    """

    mass: float = 0.2
    yaw_inertia: float = 0.2
    tyre_stiffness: float = 0.2
    friction: float = 0.2
    motor_gain: float = 0.2
    delay_s: float = 0.04
    noise_xy_m: float = 0.002
    noise_psi_rad: float = 0.002
    noise_v_mps: float = 0.005

    ROBOT: ClassVar[str] = "car"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"perturbation {f.name} must be a finite number >= 0, got {v!r}")
        for k in RELATIVE:
            if getattr(self, k) >= 1.0:
                raise ValueError(f"perturbation {k} must be < 1 (a factor 1 - {k} must stay "
                                 f"positive), got {getattr(self, k)}")

    def sample(self, seed: int) -> PerturbedCar:
        """The perturbed car of ``seed``: its constants drawn, its noise stream seeded."""
        rng = np.random.default_rng([int(seed), 16])
        params = dynamics.nominal_params()
        factors = self.draw_factors(rng, RELATIVE)
        for key, (names, divide) in RELATIVE.items():
            for n in names:
                params[n] = params[n] / factors[key] if divide else params[n] * factors[key]
        delay = int(round(self.delay_s / dynamics.DT))
        noise = np.array([self.noise_xy_m, self.noise_xy_m, self.noise_psi_rad, self.noise_v_mps, 0, 0])
        nominal = all(f == 1.0 for f in factors.values())
        return PerturbedCar(None if nominal else params, factors, delay, noise, rng)


class PerturbedCar:
    """A car to execute actions on, one step at a time (the plant of a controller).

    Not a Robot: it has a state of its own (the actions still in the delay line, the noise
    stream). ``step`` applies the action sent ``delay_steps`` steps ago (zeros at first).
    """

    def __init__(self, params: dict[str, float] | None, factors: dict[str, float], delay_steps: int,
                 noise_std: np.ndarray, rng: np.random.Generator):
        self.params = params
        self.factors = factors
        self.delay_steps = int(delay_steps)
        self.noise_std = np.asarray(noise_std, dtype=np.float64)
        self._rng = rng
        self._queue: list[np.ndarray] = [np.zeros(dynamics.ACTION_DIM)] * self.delay_steps

    @property
    def pending(self) -> list[np.ndarray]:
        """Actions sent but not yet applied, oldest first."""
        return list(self._queue)

    def step(self, state: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The state one step after ``state`` when ``action`` is sent now."""
        self._queue.append(np.asarray(action, dtype=np.float64))
        applied = self._queue.pop(0)
        s = np.asarray(state, dtype=np.float64)[None]
        a = applied[None, None]
        if self.params is None:
            nxt = dynamics.propagate(s, a)[0, 1]
        else:
            nxt = dynamics.propagate_numpy(s, a, self.params)[0, 1]
        if self.noise_std.any():
            nxt = nxt + self._rng.normal(0.0, 1.0, dynamics.STATE_DIM) * self.noise_std
            nxt[3] = max(nxt[3], dynamics.V_LIMITS[0])
        return nxt
