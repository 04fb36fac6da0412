"""The numba versions of the kernels in ``_ckernels.c``, with the same signatures and results.

:mod:`ditree_envs.kernels` runs these only where the C extension was not built (no compiler at
install time) or when ``DITREE_KERNELS=numba`` asks for them; the tests run both and compare them
bit for bit. Importing this module imports numba (about 0.3-0.5 s of a fresh process, with its
first dispatch), which is why it is not the default.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def disc_hit(x, y, code, w, h, xc, yc, inv_s, rr):
    u = (x + xc) * inv_s
    v = (yc - y) * inv_s
    if not (u >= 0.0 and u < w and v >= 0.0 and v < h):  # also catches NaN
        return True
    c = int(u)
    r = int(v)
    k = code[r * w + c]
    if k & 16:
        return True
    if k == 0:
        return False
    fx = u - c
    fy = v - r
    gx = 1.0 - fx
    gy = 1.0 - fy
    lo_x = fx < rr
    hi_x = gx < rr
    lo_y = fy < rr
    hi_y = gy < rr
    if (lo_x and k & 8) or (hi_x and k & 32) or (lo_y and k & 2) or (hi_y and k & 128):
        return True
    rr2 = rr * rr
    if lo_x and lo_y and k & 1 and fx * fx + fy * fy < rr2:
        return True
    if hi_x and lo_y and k & 4 and gx * gx + fy * fy < rr2:
        return True
    if lo_x and hi_y and k & 64 and fx * fx + gy * gy < rr2:
        return True
    if hi_x and hi_y and k & 256 and gx * gx + gy * gy < rr2:
        return True
    return False


@njit(cache=True)
def discs_hit(xs, ys, code, w, h, xc, yc, inv_s, rr, out):
    for i in range(xs.shape[0]):
        out[i] = disc_hit(xs[i], ys[i], code, w, h, xc, yc, inv_s, rr)


@njit(cache=True)
def heading_pair_hits(states, cols, offset, code, w, h, xc, yc, inv_s, rr, out):
    for i in range(states.shape[0]):
        x, y, psi = states[i, 0], states[i, 1], states[i, 2]
        c = math.cos(psi) * offset
        s = math.sin(psi) * offset
        out[i] = (disc_hit(x + c, y + s, code, w, h, xc, yc, inv_s, rr)
                  or disc_hit(x - c, y - s, code, w, h, xc, yc, inv_s, rr))


@njit(cache=True)
def _clipf(v, lo, hi):
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True)
def _car_step(p, x, y, psi, v, D, delta, u_D, u_delta):
    u_D = _clipf(u_D, p[8], p[9])
    u_delta = _clipf(u_delta, p[10], p[11])
    fx = (p[3] - p[4] * v) * D - p[6] * v * v - p[5] * math.tanh(5.0 * v)
    beta = p[1] * delta
    dx = v * math.cos(psi + beta)
    dy = v * math.sin(psi + beta)
    dpsi = p[2] * v * delta
    dv = (fx / p[0]) * math.cos(beta)
    dt = p[7]
    return (x + dt * dx, y + dt * dy, psi + dt * dpsi, _clipf(v + dt * dv, p[16], p[17]),
            _clipf(D + dt * u_D, p[12], p[13]), _clipf(delta + dt * u_delta, p[14], p[15]))


@njit(cache=True)
def car_propagate(states, actions, model, B, T, out):
    for b in range(B):
        x, y, psi, v, D, delta = (states[b, 0], states[b, 1], states[b, 2], states[b, 3],
                                  states[b, 4], states[b, 5])
        out[b, 0, :] = states[b, :6]
        for t in range(T):
            x, y, psi, v, D, delta = _car_step(model, x, y, psi, v, D, delta, actions[b, t, 0],
                                               actions[b, t, 1])
            out[b, t + 1, 0] = x
            out[b, t + 1, 1] = y
            out[b, t + 1, 2] = psi
            out[b, t + 1, 3] = v
            out[b, t + 1, 4] = D
            out[b, t + 1, 5] = delta


@njit(cache=True)
def car_step(x, y, psi, v, D, delta, u_D, u_delta, model):
    return _car_step(model, x, y, psi, v, D, delta, u_D, u_delta)


@njit(cache=True)
def point_propagate(states, actions, model, B, T, out):
    a, g, dt, vc = model[0], model[1], model[2], model[3]
    for b in range(B):
        x, y, vx, vy = states[b, 0], states[b, 1], states[b, 2], states[b, 3]
        out[b, 0, 0], out[b, 0, 1], out[b, 0, 2], out[b, 0, 3] = x, y, vx, vy
        for t in range(T):
            ux = _clipf(actions[b, t, 0], -1.0, 1.0)
            uy = _clipf(actions[b, t, 1], -1.0, 1.0)
            vx = a * _clipf(vx, -vc, vc) + g * ux
            vy = a * _clipf(vy, -vc, vc) + g * uy
            x = x + dt * vx
            y = y + dt * vy
            out[b, t + 1, 0], out[b, t + 1, 1], out[b, t + 1, 2], out[b, t + 1, 3] = x, y, vx, vy
