"""The single-track dynamic car (1:43-scale race car of the acados example), defined once.

State (6-D): ``x, y`` [m], ``psi`` heading [rad], ``v`` forward speed [m/s], ``D`` throttle level,
``delta`` steering angle [rad, + = left]. Action (2-D): ``u_D`` throttle rate and ``u_delta``
steering rate [rad/s]: the controls are rates, not levels.

The model's equations live in one function, :func:`derivatives`, written against a math backend.
The same function builds the CasADi symbolic model (:func:`casadi_model`), the batched numpy
integrator :func:`propagate` that the env, the planners, the data generator and the validator all
call, and the scalar :func:`step_scalar` used inside OMPL's per-step Python callbacks.

Limits (a deliberate choice; the paper's code declares them but enforces only the first and v):
    * actions are clipped to ``u_D in [-10, 10]`` and ``u_delta in [-2, 2]``;
    * after each explicit-Euler step ``D`` is clipped to ``[-1, 1]``, ``delta`` to ``[-0.4, 0.4]``
      and ``v`` to ``[0, 10]`` (no reversing).
``psi`` is integrated unwrapped; compare headings with :func:`wrap_angle`.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

DT = 0.02  # s, one env step = one explicit Euler step

# 1:43-scale car constants
M = 0.043
C1 = 0.5
C2 = 15.5
CM1 = 0.28
CM2 = 0.05
CR0 = 0.011
CR2 = 0.006

STATE_NAMES = ("x", "y", "psi", "v", "D", "delta")
ACTION_NAMES = ("u_D", "u_delta")
STATE_DIM = 6
ACTION_DIM = 2

ACTION_LOW = np.array([-10.0, -2.0])
ACTION_HIGH = np.array([10.0, 2.0])
D_LIMITS = (-1.0, 1.0)
DELTA_LIMITS = (-0.4, 0.4)
V_LIMITS = (0.0, 10.0)


def derivatives(x, y, psi, v, D, delta, u_D, u_delta, lib):
    """Time derivatives of the six states; ``lib`` supplies cos, sin and tanh.

    Works on floats (``lib=math``), numpy arrays (``lib=numpy``) and CasADi symbols (``lib=casadi``).
    """
    fx = (CM1 - CM2 * v) * D - CR2 * v * v - CR0 * lib.tanh(5.0 * v)
    beta = C1 * delta
    return (
        v * lib.cos(psi + beta),
        v * lib.sin(psi + beta),
        C2 * v * delta,
        (fx / M) * lib.cos(beta),
        u_D,
        u_delta,
    )


def casadi_model():
    """The CasADi symbolic model: ``f(state[6], action[2]) -> d state / dt`` and a one-step map.

    Returns:
        A namespace with ``x``, ``u`` (symbols), ``xdot`` (expression), ``f_expl`` (a CasADi
        Function for the derivatives) and ``step`` (a CasADi Function for one Euler step with the
        limits applied).
    """
    import casadi as ca

    x = ca.SX.sym("x", STATE_DIM)
    u = ca.SX.sym("u", ACTION_DIM)
    uc = ca.fmin(ca.fmax(u, ca.DM(ACTION_LOW)), ca.DM(ACTION_HIGH))
    xdot = ca.vertcat(*derivatives(*[x[i] for i in range(STATE_DIM)], uc[0], uc[1], lib=ca))
    f_expl = ca.Function("f_expl", [x, u], [xdot], ["x", "u"], ["xdot"])
    nxt = x + DT * xdot
    lo = ca.DM([-ca.inf, -ca.inf, -ca.inf, V_LIMITS[0], D_LIMITS[0], DELTA_LIMITS[0]])
    hi = ca.DM([ca.inf, ca.inf, ca.inf, V_LIMITS[1], D_LIMITS[1], DELTA_LIMITS[1]])
    step = ca.Function("step", [x, u], [ca.fmin(ca.fmax(nxt, lo), hi)], ["x", "u"], ["x_next"])
    return SimpleNamespace(x=x, u=u, xdot=xdot, f_expl=f_expl, step=step)


def _check_shapes(states: np.ndarray, actions: np.ndarray) -> None:
    if states.ndim != 2 or states.shape[1] != STATE_DIM:
        raise ValueError(f"states must have shape [B, {STATE_DIM}], got {states.shape}")
    if actions.ndim != 3 or actions.shape[2] != ACTION_DIM:
        raise ValueError(f"actions must have shape [B, T, {ACTION_DIM}], got {actions.shape}")
    if actions.shape[0] != states.shape[0]:
        raise ValueError(f"batch sizes differ: {states.shape[0]} states, {actions.shape[0]} action rows")
    if not np.isfinite(actions).all():
        raise ValueError("actions contain NaN or inf")
    if not np.isfinite(states).all():
        raise ValueError("states contain NaN or inf")


def propagate(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Integrate a batch of action sequences: ``states[B, 6], actions[B, T, 2] -> [B, T+1, 6]``.

    Row ``t`` of the result is the state after ``t`` steps; row 0 is the input state. Stateless
    and deterministic; explicit Euler at :data:`DT` with the limits of the module docstring.
    """
    states = np.asarray(states, dtype=np.float64)
    actions = np.asarray(actions, dtype=np.float64)
    _check_shapes(states, actions)
    B, T, _ = actions.shape
    out = np.empty((B, T + 1, STATE_DIM))
    out[:, 0] = states
    u = np.clip(actions, ACTION_LOW, ACTION_HIGH)
    uD = np.ascontiguousarray(u[:, :, 0].T)
    ud = np.ascontiguousarray(u[:, :, 1].T)
    x, y, psi, v, D, delta = (states[:, i].copy() for i in range(STATE_DIM))
    for t in range(T):
        dx, dy, dpsi, dv, dD, ddelta = derivatives(x, y, psi, v, D, delta, uD[t], ud[t], np)
        x = x + DT * dx
        y = y + DT * dy
        psi = psi + DT * dpsi
        v = np.clip(v + DT * dv, *V_LIMITS)
        D = np.clip(D + DT * dD, *D_LIMITS)
        delta = np.clip(delta + DT * ddelta, *DELTA_LIMITS)
        row = out[:, t + 1]
        row[:, 0] = x
        row[:, 1] = y
        row[:, 2] = psi
        row[:, 3] = v
        row[:, 4] = D
        row[:, 5] = delta
    return out


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def step_scalar(s, u_D: float, u_delta: float) -> tuple[float, ...]:
    """One Euler step for one state given as six floats; for per-step callbacks (OMPL)."""
    x, y, psi, v, D, delta = s
    u_D = _clip(u_D, ACTION_LOW[0], ACTION_HIGH[0])
    u_delta = _clip(u_delta, ACTION_LOW[1], ACTION_HIGH[1])
    dx, dy, dpsi, dv, dD, ddelta = derivatives(x, y, psi, v, D, delta, u_D, u_delta, math)
    return (x + DT * dx, y + DT * dy, psi + DT * dpsi, _clip(v + DT * dv, *V_LIMITS),
            _clip(D + DT * dD, *D_LIMITS), _clip(delta + DT * ddelta, *DELTA_LIMITS))


def wrap_angle(a):
    """Wrap angle(s) to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
