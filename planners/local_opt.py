"""A local optimiser of a path's own actions: a window of them replaced by fewer steps.

The anytime planners' searches (SST's tree, DiTree-SST's policy shortcuts and follows) improve a
path by trying whole new edges; once a path is locally tight for those edges, what is left is
timing: a turn taken a little sooner, a throttle held a little longer. :func:`shorten_window`
does that with the robot's own dynamics and clearance, no learned part:

* a window of ``n`` steps of the path, ``actions[i:j]``, is to be driven in ``n - d`` steps,
  from the same state ``states[i]`` to the same state ``states[j]`` (every coordinate within
  ``rel_tol`` of the path's spread of it), so the rest of the path's actions still fit; a window
  that ends the path must instead end inside the goal disc;
* the ``n - d`` actions start as the window's actions resampled onto fewer steps, and a
  Levenberg-Marquardt loop drives the residuals to zero: the end state's miss, and each step's
  footprint depth inside ``margin`` of a wall (a penalty, so the loop pushes the path off the
  walls); action limits by projection (clipping);
* the Jacobian is taken by forward differences, all ``m (n - d)`` perturbed rollouts in one
  batched :meth:`~ditree_envs.problem.PlanningProblem.propagate` call (the car's compiled
  kernel makes that a few milliseconds for a 64-step window).

The result is only a candidate: the caller re-simulates the whole path from the start and keeps
it when it is valid and cheaper (``DiTreeSSTBackbone._accept``), so nothing here has to be exact.
It needs a robot whose propagation is cheap in large batches (the car; the ant's MuJoCo steps
are not) and a :meth:`clearance`.
"""

from __future__ import annotations

import numpy as np

from ditree_envs.problem import PlanningProblem


def _residuals(problem: PlanningProblem, s0: np.ndarray, U: np.ndarray, target: np.ndarray | None,
               tol: np.ndarray, goal_in: float, goal_tol: float, margin: float,
               depth_tol: float) -> np.ndarray:
    """``U[B, n, m]`` from ``s0`` -> residuals ``[B, k]``, each in units of its own tolerance: the
    end state's miss of ``target`` (or, with ``target`` None, how far the end position lies
    outside the disc of radius ``goal_in`` about the goal), then each step's depth inside
    ``margin`` of a wall."""
    S = problem.propagate(np.repeat(s0[None], len(U), axis=0), U)
    if target is None:
        p = problem.robot.position(S[:, -1]) - problem.goal
        dist = np.linalg.norm(p, axis=1, keepdims=True)
        end = p * np.maximum(0.0, 1.0 - goal_in / np.maximum(dist, 1e-12)) / goal_tol
    else:
        end = (S[:, -1] - target) / tol
    depth = np.maximum(0.0, margin - problem.clearance(S[:, 1:])) / depth_tol
    return np.concatenate([end, depth], axis=1)


def levenberg_marquardt(problem: PlanningProblem, s0: np.ndarray, U0: np.ndarray,
                        target: np.ndarray | None, tol: np.ndarray, margin: float,
                        iters: int = 25, deadline=None) -> np.ndarray | None:
    """The actions ``[n, m]`` from ``U0`` whose residuals (:func:`_residuals`) are all within
    tolerance, or None when the loop stalls, runs out of ``iters`` or the ``deadline`` expires."""
    lo, hi = problem.action_low, problem.action_high
    scale = hi - lo
    goal_tol = 0.02 * problem.goal_tolerance
    args = (target, tol, problem.goal_tolerance - 2.0 * goal_tol, goal_tol, margin, 0.1 * margin)
    U = np.clip(U0, lo, hi)
    n, m = U.shape
    r = _residuals(problem, s0, U[None], *args)[0]
    f, lam, h = float(r @ r), 1e-3, 1e-5
    k = np.arange(n * m)
    for _ in range(iters):
        if f < 1.0:
            return U
        if deadline is not None and deadline.expired():
            return None
        P = np.repeat(U[None], n * m, axis=0)
        P[k, k // m, k % m] += h * scale[k % m]
        J = (_residuals(problem, s0, P, *args) - r[None]).T / h    # [residuals, n m], per action range
        g, H = J.T @ r, J.T @ J
        damp = np.diag(H) + 1e-9
        while True:
            dz = -np.linalg.solve(H + lam * np.diag(damp), g)
            Un = np.clip(U + dz.reshape(n, m) * scale, lo, hi)
            rn = _residuals(problem, s0, Un[None], *args)[0]
            fn = float(rn @ rn)
            if fn < f:
                U, r, f, lam = Un, rn, fn, max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
            if lam > 1e8:
                return None
    return U if f < 1.0 else None


def rejoin_tolerance(states: np.ndarray, rel_tol: float = 1e-3) -> np.ndarray:
    """How close, per coordinate, a window's end state must come to the path's state there:
    ``rel_tol`` of the path's spread of that coordinate (``states[T+1, n]``), plus ``rel_tol``
    of 1 cm for a coordinate the path never moves."""
    return rel_tol * (np.asarray(states).std(axis=0) + 0.01)


def shorten_window(problem: PlanningProblem, actions: np.ndarray, states: np.ndarray,
                   rng: np.random.Generator, window: int, iters: int = 25, rel_tol: float = 1e-3,
                   deadline=None) -> np.ndarray | None:
    """One attempt: a random window of at most ``window`` steps of the path (``actions[T, m]``,
    ``states[T+1, n]`` from the start), driven in 2-8 % fewer steps (see the module docstring).
    Returns the whole new action sequence, or None when the optimiser found none; the caller
    re-simulates and validates it."""
    T = len(actions)
    if T < 2:
        return None
    i = int(rng.integers(0, T - 1))
    j = min(T, i + int(window))
    d = max(1, int(round(rng.uniform(0.02, 0.08) * (j - i))))
    if j - i - d < 1:
        return None
    seg = actions[i:j]
    src = np.linspace(0.0, len(seg) - 1.0, len(seg) - d)
    U0 = np.column_stack([np.interp(src, np.arange(len(seg)), seg[:, c]) for c in range(seg.shape[1])])
    margin = problem.effective_margin + 0.01
    U = levenberg_marquardt(problem, states[i], U0, None if j == T else states[j],
                            rejoin_tolerance(states, rel_tol), margin, iters, deadline)
    if U is None:
        return None
    return np.concatenate([actions[:i], U, actions[j:]])
