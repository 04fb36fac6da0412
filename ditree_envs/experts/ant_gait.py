"""The ant expert's gait: a CPG trot with joint PD tracking, steered toward a waypoint.

:class:`CPGController` turns ant states and world waypoints into torques, batched over ants;
:class:`GaitParams` holds its sixteen tuned parameters. The steering and gait formulas are in
:mod:`ditree_envs.experts.ant_expert`'s docstring (layers 2 and 3).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

from ..ant.robot import ANT, DT, NQ, STATE_DIM, AntRobot
from ..collision import DiscChecker
from ..maze import Maze

PARAMS_FILE = "ant_expert_params.json"

LEG_AZIMUTH = np.radians([45.0, 135.0, 225.0, 315.0])
RADIAL = np.stack([np.cos(LEG_AZIMUTH), np.sin(LEG_AZIMUTH)], axis=1)     # [4, 2]
TANGENT = np.stack([-np.sin(LEG_AZIMUTH), np.cos(LEG_AZIMUTH)], axis=1)   # [4, 2], CCW
ANKLE_SIGN = np.array([1.0, -1.0, -1.0, 1.0])   # ankle ranges [30, 70] deg (legs 1, 4), [-70, -30] (2, 3)
PAIR = np.array([0.0, 1.0, 0.0, 1.0])           # legs 2 and 4 run pair_phase behind legs 1 and 3
ANKLE_MIN, ANKLE_MAX = np.radians(30.0), np.radians(70.0)
HINGES = slice(7, NQ)                            # hinge angles in the state, h1 a1 h2 a2 h3 a3 h4 a4
HINGE_RATES = slice(NQ + 6, STATE_DIM)
YAW_RATE = NQ + 5                                # body-frame angular velocity about the torso's z
#: actuator j drives hinge ACTUATOR_HINGE[j] (ant.xml lists hip_4, ankle_4 first)
ACTUATOR_HINGE = np.array([6, 7, 0, 1, 2, 3, 4, 5])


@dataclass(frozen=True)
class GaitParams:
    """Steering and gait (formulas in :mod:`ditree_envs.experts.ant_expert`). Angles in rad, gains in
    action units.

    The defaults are the hand-set starting point of the tuning; :meth:`load` gives the tuned set.
    """

    freq: float = 2.4            # Hz, gait frequency
    hip_amp: float = 0.64        # rad, hip stroke amplitude
    lift: float = 0.59           # rad, ankle lift in the swing half-cycle
    ank0: float = 0.78           # rad, stance ankle angle (larger pushes the foot down)
    kp: float = 1.9              # action per rad of joint error (1 = 150 N m)
    kd: float = 0.14             # action per rad/s of joint rate
    delta: float = 0.92          # rad, phase lead of the hip stroke over the lift
    pair_phase: float = 4.14     # rad, phase of legs 2/4 behind legs 1/3
    radial_gain: float = 0.27    # rad, radial ankle modulation along the travel direction
    turn_gain: float = 0.0       # stroke per rad/s of yaw rate (yaw damping)
    smoothing: float = 0.2       # per-step low-pass weight of the travel direction
    tilt_low: float = 0.5        # up-axis z at which the tilt reflex has cut the gait to zero
    lookahead: float = 1.5       # m, carrot distance along the segment to the waypoint
    drift_gain: float = 0.5      # s/m, steer against the velocity across the travel direction
    wall_gain: float = 0.0       # steer away from walls, per unit of (margin - clearance) / margin
    wall_margin: float = 0.4     # m, torso-disc clearance below which walls push back

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    def vector(self) -> np.ndarray:
        return np.array([getattr(self, n) for n in self.names()])

    @classmethod
    def from_vector(cls, x: Sequence[float]) -> GaitParams:
        return cls(**{n: float(v) for n, v in zip(cls.names(), x)})

    @classmethod
    def load(cls, path: str | Path | None = None) -> GaitParams:
        """The parameters in a JSON file (``{"params": {...}}``); the shipped tuned set by default."""
        if path is None:
            text = (resources.files("ditree_envs") / "assets" / PARAMS_FILE).read_text()
        else:
            text = Path(path).read_text()
        data = json.loads(text)
        params = data.get("params", data)
        unknown = set(params) - set(cls.names())
        if unknown:
            raise ValueError(f"unknown gait parameter(s) {sorted(unknown)}; known: {cls.names()}")
        return cls(**{k: float(v) for k, v in params.items()})

def _param_arrays(params: GaitParams | Sequence[GaitParams], n: int) -> dict[str, np.ndarray]:
    """``{name: [n] array}`` from one parameter set or one per episode."""
    if isinstance(params, GaitParams):
        params = [params] * n
    if len(params) != n:
        raise ValueError(f"got {len(params)} parameter sets for {n} episodes")
    return {k: np.array([getattr(p, k) for p in params], dtype=np.float64) for k in GaitParams.names()}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


class CPGController:
    """The CPG + PD controller for a batch of ants (one parameter set each, or one for all).

    Args:
        params: a :class:`GaitParams`, or a sequence with one per ant (CMA-ES evaluates a whole
            population in one batch).
        n: number of ants.
        phase0: initial gait phase per ant [rad] (default 0).
    """

    def __init__(self, params: GaitParams | Sequence[GaitParams], n: int,
                 phase0: np.ndarray | None = None, maze: Maze | None = None):
        self.n = int(n)
        self.walls = None if maze is None else DiscChecker(maze, ANT.torso_radius)
        self.p = _param_arrays(params, self.n)
        self.phase = np.zeros(self.n) if phase0 is None else np.asarray(phase0, dtype=np.float64).copy()
        self.direction = np.full((self.n, 2), np.nan)   # filtered world travel direction

    def steer(self, states: np.ndarray, targets: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """The unfiltered world travel direction ``[n, 2]``: toward a carrot ``lookahead`` metres
        along the segment ``anchor -> target`` past the torso's projection (never beyond the
        target), bent against the velocity across that direction (``drift_gain``)."""
        p = self.p
        xy = states[:, :2]
        seg = targets - anchors
        length = np.linalg.norm(seg, axis=1)
        u = seg / np.maximum(length, 1e-9)[:, None]
        along = np.clip(np.einsum("ij,ij->i", xy - anchors, u), 0.0, length)
        carrot = anchors + u * np.minimum(along + p["lookahead"], length)[:, None]
        carrot = np.where((length > 1e-6)[:, None], carrot, targets)
        raw = _unit(carrot - xy)
        v = states[:, NQ:NQ + 2]   # world-frame linear velocity of the torso
        across = v - np.einsum("ij,ij->i", v, raw)[:, None] * raw
        d = raw - p["drift_gain"][:, None] * across
        if self.walls is not None and np.any(p["wall_gain"] > 0):
            x, y = xy[:, 0], xy[:, 1]
            h = 0.05
            clr = self.walls.clearance(x, y)
            grad = np.stack([self.walls.clearance(x + h, y) - self.walls.clearance(x - h, y),
                             self.walls.clearance(x, y + h) - self.walls.clearance(x, y - h)], axis=1)
            push = p["wall_gain"] * np.clip((p["wall_margin"] - clr) / p["wall_margin"], 0.0, 1.0)
            d = _unit(d) + push[:, None] * _unit(grad)
        return _unit(d)

    def __call__(self, states: np.ndarray, targets: np.ndarray, anchors: np.ndarray | None = None,
                 amplitude: np.ndarray | float = 1.0) -> np.ndarray:
        """Torques ``[n, 8]`` in actuator order, then advance the phase by one step.

        Args:
            states: ``[n, 29]`` ant states.
            targets: ``[n, 2]`` world waypoints.
            anchors: ``[n, 2]`` where each ant's segment to its waypoint starts (the previous
                waypoint); ``None`` aims straight at the waypoints.
            amplitude: ``[n]`` or scalar gait amplitude in [0, 1] (the arrival ramp); the tilt
                reflex multiplies it.
        """
        p = self.p
        s = np.asarray(states, dtype=np.float64)
        raw = self.steer(s, targets, s[:, :2] if anchors is None else anchors)
        fresh = np.isnan(self.direction[:, 0])
        d = np.where(fresh[:, None], raw, self.direction + p["smoothing"][:, None] * (raw - self.direction))
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        self.direction = d
        yaw = AntRobot.heading(s)
        c, sn = np.cos(yaw), np.sin(yaw)
        body = np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1]], axis=1)
        along = body @ TANGENT.T     # [n, 4] d . t_i
        radial = body @ RADIAL.T     # [n, 4] d . r_i

        up = AntRobot.up_z(s)
        tilt = np.sqrt(np.clip((up - p["tilt_low"]) / np.maximum(1.0 - p["tilt_low"], 1e-6), 0.0, 1.0))
        amp = tilt * amplitude

        psi = self.phase[:, None] + p["pair_phase"][:, None] * PAIR[None, :]
        turn = -p["turn_gain"][:, None] * s[:, YAW_RATE, None]
        hip = (amp * p["hip_amp"])[:, None] * np.clip(along + turn, -1.5, 1.5) \
            * np.cos(psi + p["delta"][:, None])
        sin = np.sin(psi)
        ankle = p["ank0"][:, None] - (amp * p["lift"])[:, None] * np.maximum(0.0, -sin) \
            + (amp * p["radial_gain"])[:, None] * radial * sin
        ankle = ANKLE_SIGN * np.clip(ankle, ANKLE_MIN, ANKLE_MAX)

        target = np.empty((self.n, 8))
        target[:, 0::2] = hip
        target[:, 1::2] = ankle
        q = s[:, HINGES]
        qd = s[:, HINGE_RATES]
        torque = np.clip(p["kp"][:, None] * (target - q) - p["kd"][:, None] * qd, -1.0, 1.0)
        self.phase = np.mod(self.phase + 2.0 * np.pi * p["freq"] * DT, 2.0 * np.pi)
        return torque[:, ACTUATOR_HINGE]
