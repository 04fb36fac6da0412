"""Executing a planned car path on a perturbed car: open loop, MPC, pure pursuit.

A controller gets the planned states and actions once (:meth:`reset`) and is then asked for one
action per 0.02 s step given the measured state and the actions still in the car's delay line.
Both feedback controllers compensate the delay the same way: they predict, with the nominal
model, where the car will be when the action arrives, and control that state against the plan
at that time.

* ``open-loop`` sends the planned actions unchanged.
* ``mpc`` is a linear time-varying MPC on the single-track model: the model's equations
  (:func:`ditree_envs.car.dynamics.derivatives`, built as CasADi symbols) are linearised along the
  planned states, and at every step a finite-horizon quadratic tracking problem over the next
  :attr:`MPCConfig.horizon` steps is solved by a Riccati recursion (its solution is a gain on
  the state error; the recursion for every start step runs once per plan, batched). The action
  limits are applied by saturation; the state limits are left to the car.
* ``pure-pursuit`` steers towards the planned point a lookahead distance ahead of the nearest
  planned point, and a proportional speed loop around the planned throttle follows the planned
  speed at that point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ditree_envs.car import dynamics
from ditree_envs.car.perturbed import PerturbedCar
from ditree_envs.problem import PlanningProblem

CONTROLLERS = ("open-loop", "mpc", "pure-pursuit")
#: Extra time a feedback controller gets past the planned duration: ``1.25 * T + 2 s``.
OVERTIME_FACTOR = 1.25
OVERTIME_S = 2.0


@dataclass(frozen=True)
class MPCConfig:
    """Weights of the tracking cost (per state x, y, psi, v, D, delta and per action) and horizon."""

    horizon: int = 25
    q: tuple[float, ...] = (40.0, 40.0, 4.0, 0.5, 0.05, 0.05)
    r: tuple[float, ...] = (0.002, 0.02)
    q_final: float = 4.0  # terminal weight = q_final * q


@dataclass(frozen=True)
class PurePursuitConfig:
    """Lookahead ``max(lookahead_m, lookahead_s * v)``, steering and speed-loop gains."""

    lookahead_m: float = 0.25
    lookahead_s: float = 0.25
    steer_gain: float = 20.0
    speed_gain: float = 0.5
    throttle_gain: float = 20.0


def _linearise(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``A[t] = I + dt * df/dx`` at each planned state/action (``[T+1, 6, 6]``), from the model's
    own equations as CasADi symbols."""
    import casadi as ca

    x = ca.SX.sym("x", dynamics.STATE_DIM)
    u = ca.SX.sym("u", dynamics.ACTION_DIM)
    f = ca.vertcat(*dynamics.derivatives(*[x[i] for i in range(dynamics.STATE_DIM)], u[0], u[1], lib=ca))
    jac = ca.Function("jac_x", [x, u], [ca.jacobian(f, x)]).map(len(states))
    u_pad = np.vstack([actions, np.zeros((len(states) - len(actions), dynamics.ACTION_DIM))])
    j = np.asarray(jac(states.T, u_pad.T))  # [6, 6 * (T+1)], blocks side by side
    j = j.reshape(dynamics.STATE_DIM, len(states), dynamics.STATE_DIM).transpose(1, 0, 2)
    return np.eye(dynamics.STATE_DIM)[None] + dynamics.DT * j


_B = dynamics.DT * np.array([[0, 0], [0, 0], [0, 0], [0, 0], [1, 0], [0, 1]], dtype=np.float64)


def _state_error(s: np.ndarray, ref: np.ndarray) -> np.ndarray:
    e = s - ref
    e[..., 2] = dynamics.wrap_angle(e[..., 2])
    return e


class Controller:
    """One action per step from the measured state (see the module docstring)."""

    name = ""

    def reset(self, states: np.ndarray, actions: np.ndarray, delay_steps: int) -> None:
        self.ref = np.asarray(states, dtype=np.float64)
        self.ref_u = np.asarray(actions, dtype=np.float64)
        self.delay = int(delay_steps)

    def max_steps(self) -> int:
        return int(np.ceil(OVERTIME_FACTOR * len(self.ref_u) + OVERTIME_S / dynamics.DT))

    def action(self, t: int, state: np.ndarray, pending: list[np.ndarray]) -> np.ndarray:
        raise NotImplementedError

    def _predicted(self, state: np.ndarray, pending: list[np.ndarray]) -> np.ndarray:
        """Where the nominal car is when an action sent now reaches it."""
        if not pending:
            return state
        return dynamics.propagate(state[None], np.asarray(pending)[None])[0, -1]

    def _ref_at(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        i = min(t, len(self.ref) - 1)
        u = self.ref_u[t] if t < len(self.ref_u) else np.zeros(dynamics.ACTION_DIM)
        return self.ref[i], u


class OpenLoop(Controller):
    name = "open-loop"

    def max_steps(self) -> int:
        return len(self.ref_u)

    def action(self, t, state, pending):
        return self.ref_u[t]


class MPC(Controller):
    name = "mpc"

    def __init__(self, cfg: MPCConfig | None = None):
        self.cfg = cfg or MPCConfig()

    def reset(self, states, actions, delay_steps):
        super().reset(states, actions, delay_steps)
        A = _linearise(self.ref, self.ref_u)
        T1 = len(A)
        Q = np.diag(self.cfg.q)
        R = np.diag(self.cfg.r)
        B = _B
        P = np.broadcast_to(self.cfg.q_final * Q, (T1, 6, 6)).copy()
        K = np.zeros((T1, 2, 6))
        for k in range(self.cfg.horizon - 1, -1, -1):  # backwards over the window of every start t
            Ak = A[np.minimum(np.arange(T1) + k, T1 - 1)]
            BtP = np.einsum("ji,tjk->tik", B, P)                       # B' P   [T, 2, 6]
            S = R[None] + BtP @ B[None]                                # R + B' P B
            K = np.linalg.solve(S, BtP @ Ak)                           # [T, 2, 6]
            P = Q[None] + np.transpose(Ak, (0, 2, 1)) @ P @ (Ak - B[None] @ K)
        self.K = K

    def action(self, t, state, pending):
        s = self._predicted(state, pending)
        ti = t + len(pending)
        ref, u_ref = self._ref_at(ti)
        gain = self.K[min(ti, len(self.K) - 1)]
        u = u_ref - gain @ _state_error(s, ref)
        return np.clip(u, dynamics.ACTION_LOW, dynamics.ACTION_HIGH)


class PurePursuit(Controller):
    name = "pure-pursuit"

    def __init__(self, cfg: PurePursuitConfig | None = None):
        self.cfg = cfg or PurePursuitConfig()

    def reset(self, states, actions, delay_steps):
        super().reset(states, actions, delay_steps)
        self.index = 0

    def action(self, t, state, pending):
        c = self.cfg
        s = self._predicted(state, pending)
        xy = self.ref[:, :2]
        window = xy[self.index: self.index + 100]
        self.index += int(np.argmin(np.linalg.norm(window - s[:2], axis=1)))
        look = max(c.lookahead_m, c.lookahead_s * s[3])
        ahead = np.linalg.norm(xy[self.index:] - s[:2], axis=1) >= look
        j = self.index + int(np.argmax(ahead)) if ahead.any() else len(xy) - 1
        d = xy[j] - s[:2]
        alpha = np.arctan2(d[1], d[0]) - s[2]
        curvature = 2.0 * np.sin(alpha) / max(np.hypot(*d), 1e-6)
        delta_cmd = np.clip(curvature / dynamics.C2, *dynamics.DELTA_LIMITS)
        ref, _ = self._ref_at(j)  # the planned speed and throttle at the lookahead point
        v_ref = ref[3] if j < len(self.ref) - 1 else max(ref[3], 0.5)
        d_cmd = np.clip(ref[4] + c.speed_gain * (v_ref - s[3]), *dynamics.D_LIMITS)
        u = np.array([c.throttle_gain * (d_cmd - s[4]), c.steer_gain * (delta_cmd - s[5])])
        return np.clip(u, dynamics.ACTION_LOW, dynamics.ACTION_HIGH)


def make_controller(name: str) -> Controller:
    """A controller by name (:data:`CONTROLLERS`); an unknown name raises a ValueError naming it."""
    table = {"open-loop": OpenLoop, "mpc": MPC, "pure-pursuit": PurePursuit}
    if name not in table:
        raise ValueError(f"unknown car controller {name!r}; choose from {', '.join(CONTROLLERS)} "
                         f"(or 'tracker', the default feedback controller)")
    return table[name]()


@dataclass
class Execution:
    """What happened when a plan was executed.

    Attributes:
        states: ``[K+1, n]`` the executed states (row 0 the start), up to the goal, the first
            collision or the time limit.
        reached: the robot entered the goal disc without a collision before.
        collided: the robot hit a wall (execution stops there).
        first_collision_s: time of the first collision (nan if none).
        deviation_m: ``[K+1]`` distance from each executed position to the planned path.
    """

    states: np.ndarray
    reached: bool
    collided: bool
    first_collision_s: float
    deviation_m: np.ndarray
    dt: float
    extra: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return (len(self.states) - 1) * self.dt


def path_deviation(planned_xy: np.ndarray, xy: np.ndarray, spacing_m: float = 0.005) -> np.ndarray:
    """Distance from each point of ``xy[K, 2]`` to the polyline ``planned_xy`` (resampled every
    ``spacing_m`` metres, so the error of the nearest-sample distance is below ``spacing_m / 2``)."""
    p = np.asarray(planned_xy, dtype=np.float64)
    if len(p) > 1:
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        n = np.maximum(1, np.ceil(seg / spacing_m).astype(int))
        pieces = [p[i] + (p[i + 1] - p[i]) * (np.arange(n[i])[:, None] / n[i]) for i in range(len(seg))]
        p = np.vstack(pieces + [p[-1:]])
    return cKDTree(p).query(np.asarray(xy, dtype=np.float64))[0]


def execute(problem: PlanningProblem, states: np.ndarray, actions: np.ndarray, plant: PerturbedCar,
            controller: Controller, max_steps: int | None = None) -> Execution:
    """Run ``controller`` on ``plant`` from ``problem.start`` until the goal, a collision or its
    step limit, checking every state with the problem's collision test and goal disc."""
    controller.reset(states, actions, plant.delay_steps)
    limit = controller.max_steps() if max_steps is None else int(max_steps)
    s = problem.start.copy()
    out = [s]
    reached = collided = False
    for t in range(limit):
        s = plant.step(s, controller.action(t, s, plant.pending))
        out.append(s)
        if not problem.is_valid(s[None])[0]:
            collided = True
            break
        if problem.goal_reached(s[None])[0]:
            reached = True
            break
    ex = np.asarray(out)
    dev = path_deviation(problem.robot.position(states), problem.robot.position(ex))
    first = (len(ex) - 1) * problem.dt if collided else float("nan")
    return Execution(ex, reached, collided, first, dev, problem.dt)
