"""The single-track dynamic car (1:43-scale race car of the acados example), defined once.

State (6-D): ``x, y`` [m], ``psi`` heading [rad], ``v`` forward speed [m/s], ``D`` throttle level,
``delta`` steering angle [rad, + = left]. Action (2-D): ``u_D`` throttle rate and ``u_delta``
steering rate [rad/s]: the controls are rates, not levels.

The model's equations live in one function, :func:`derivatives`, written against a math backend.
The same function builds the CasADi symbolic model (:func:`casadi_model`) and the batched numpy
integrator :func:`propagate_numpy`. :func:`propagate`, which the env, the planners, the data
generator and the validator all call, and the scalar :func:`step_scalar` used inside OMPL's
per-step callbacks run the same equations compiled (``ditree_envs/_ckernels.c``, or numba where
C was not built: :mod:`ditree_envs.kernels`); the tests hold the three to the same numbers.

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

from .. import kernels
from ..problem import check_batch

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


#: The car's constants, in the order of a ``params`` mapping's keys (see :func:`derivatives`).
PARAM_NAMES = ("M", "C1", "C2", "CM1", "CM2", "CR0", "CR2")


def nominal_params() -> dict[str, float]:
    """The constants of the nominal car, by :data:`PARAM_NAMES` (a perturbed model changes them)."""
    return {"M": M, "C1": C1, "C2": C2, "CM1": CM1, "CM2": CM2, "CR0": CR0, "CR2": CR2}


def model_vector(params=None) -> np.ndarray:
    """The constants and limits the compiled kernels read, ``[18]``: :data:`PARAM_NAMES`' seven
    constants, ``DT``, then the (low, high) pairs of ``u_D``, ``u_delta``, ``D``, ``delta`` and
    ``v`` (``ditree_envs/_ckernels.c``, ``car_step``)."""
    p = nominal_params() if params is None else params
    return np.array([float(p[k]) for k in PARAM_NAMES] + [DT, ACTION_LOW[0], ACTION_HIGH[0], ACTION_LOW[1],
                     ACTION_HIGH[1], *D_LIMITS, *DELTA_LIMITS, *V_LIMITS], dtype=np.float64)


def _make_derivatives(cos, sin, tanh, params=None):
    """The model's equations, closed over a math backend's cos, sin and tanh and the car's
    constants (``params``, a mapping over :data:`PARAM_NAMES`; None: the nominal car)."""
    p = nominal_params() if params is None else params
    m, c1, c2, cm1, cm2, cr0, cr2 = (float(p[k]) for k in PARAM_NAMES)

    def derivatives(x, y, psi, v, D, delta, u_D, u_delta):
        fx = (cm1 - cm2 * v) * D - cr2 * v * v - cr0 * tanh(5.0 * v)
        beta = c1 * delta
        return (
            v * cos(psi + beta),
            v * sin(psi + beta),
            c2 * v * delta,
            (fx / m) * cos(beta),
            u_D,
            u_delta,
        )

    return derivatives


def derivatives(x, y, psi, v, D, delta, u_D, u_delta, lib, params=None):
    """Time derivatives of the six states; ``lib`` supplies cos, sin and tanh.

    Works on floats (``lib=math``), numpy arrays (``lib=numpy``) and CasADi symbols (``lib=casadi``).
    ``params`` (a mapping over :data:`PARAM_NAMES`) replaces the car's constants: a perturbed car
    is these equations with other numbers, not a second model.
    """
    return _make_derivatives(lib.cos, lib.sin, lib.tanh, params)(x, y, psi, v, D, delta, u_D, u_delta)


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


def terminal_speed(params=None) -> float:
    """The highest forward speed the car can reach from rest [m/s]: where full throttle's drive
    force equals the drag, ``(CM1 - CM2 v) - CR2 v^2 - CR0 = 0`` (the tanh is 1 at such speeds).
    Below it, the speed under any action stays below it (the Euler step does not overshoot at
    DT: the force's slope there is about -0.1 N per m/s against M = 0.043 kg). A lower bound on
    a path's remaining duration is its straight-line distance over this speed."""
    p = nominal_params() if params is None else params
    a, b, c = float(p["CR2"]), float(p["CM2"]), float(p["CR0"]) - float(p["CM1"])
    return (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


#: :func:`model_vector` of the nominal car, what :func:`propagate` and :func:`step_scalar` use.
MODEL_VECTOR = model_vector()
MODEL_VECTOR.flags.writeable = False


def _check_shapes(states: np.ndarray, actions: np.ndarray) -> None:
    check_batch(states, actions, STATE_DIM, ACTION_DIM)


def propagate(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Integrate a batch of action sequences: ``states[B, 6], actions[B, T, 2] -> [B, T+1, 6]``.

    Row ``t`` of the result is the state after ``t`` steps; row 0 is the input state. Stateless
    and deterministic; explicit Euler at :data:`DT` with the limits of the module docstring.
    Runs compiled (:mod:`ditree_envs.kernels`, :data:`MODEL_VECTOR`'s constants); the per-step
    numpy version of :func:`derivatives`' equations, :func:`propagate_numpy`, gives the same numbers
    and is the readable reference.
    """
    states = np.ascontiguousarray(states, dtype=np.float64)
    actions = np.ascontiguousarray(actions, dtype=np.float64)
    _check_shapes(states, actions)
    out = np.empty((actions.shape[0], actions.shape[1] + 1, STATE_DIM))
    kernels.car_propagate(states, actions, MODEL_VECTOR, actions.shape[0], actions.shape[1], out)
    return out


def propagate_numpy(states: np.ndarray, actions: np.ndarray, params=None) -> np.ndarray:
    """The same integration as :func:`propagate`, vectorised over the batch with numpy.

    ``params`` (see :func:`derivatives`) integrates a car with other constants (a perturbed
    model for execution studies); the limits stay those of the module docstring.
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
        dx, dy, dpsi, dv, dD, ddelta = derivatives(x, y, psi, v, D, delta, uD[t], ud[t], np, params)
        x = x + DT * dx
        y = y + DT * dy
        psi = psi + DT * dpsi
        v = np.clip(v + DT * dv, *V_LIMITS)
        D = np.clip(D + DT * dD, *D_LIMITS)
        delta = np.clip(delta + DT * ddelta, *DELTA_LIMITS)
        out[:, t + 1] = np.column_stack([x, y, psi, v, D, delta])
    return out


def step_scalar(s, u_D: float, u_delta: float) -> tuple[float, ...]:
    """One Euler step for one state given as six floats; for per-step callbacks (OMPL)."""
    return kernels.car_step(float(s[0]), float(s[1]), float(s[2]), float(s[3]), float(s[4]), float(s[5]),
                            float(u_D), float(u_delta), MODEL_VECTOR)


def wrap_angle(a):
    """Wrap angle(s) to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
