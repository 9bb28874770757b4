"""The robot arms' numba twins (the fused flow map and the per-piece twins); see :mod:`.compiled`.

A module of their own: a cached kernel must reach them as a module attribute (``_twins.arms_rhs``),
which numba lowers without a pointer to the Python object; a plain global would make the kernel
uncacheable ("dynamic globals").
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ...kernels.fast import FLOW_MEMO, memo_sin

@njit(cache=True)
def arms_dynamics(t, x, u, p):
    a, b, c = p[0], p[1], p[2]
    dq1 = x[0] - x[2]
    dq2 = x[1] - x[3]
    out = np.empty(4)
    out[0] = x[1]
    out[1] = -a[0] * math.sin(x[0]) + b[0, 0] * dq1 + b[0, 1] * dq2 + c[0] * u[0]
    out[2] = x[3]
    out[3] = -a[1] * math.sin(x[2]) + b[1, 0] * dq1 + b[1, 1] * dq2 + c[1] * u[1]
    return out


@njit(cache=True)
def arms_output(t, x, u, p):
    return x.copy()


@njit(cache=True)
def arms_controller(t, x, u, p):
    a, c = p[0], p[2]
    out = np.empty(2)
    for i in range(2):
        p1, p2, r1, r2 = u[2 * i], u[2 * i + 1], u[4 + 2 * i], u[4 + 2 * i + 1]
        out[i] = (a[i] * (math.sin(p1) - math.sin(r1)) - (p1 - r1) - (p2 - r2)) / c[i]
    return out


@njit(cache=True)
def arms_feedforward(t, x, u, p):
    v = p[3][0] * math.sin(p[3][1] * t)
    out = np.empty(2)
    out[0] = v
    out[1] = v
    return out


# -- the whole closed loop of the arms, fused and allocation-free ------------------------------
@njit(cache=True, inline="always")
def _arms_f(a, b, c, x, o, u0, u1, out, k):
    dq1 = x[o] - x[o + 2]
    dq2 = x[o + 1] - x[o + 3]
    out[k] = x[o + 1]
    out[k + 1] = -a[0] * math.sin(x[o]) + b[0, 0] * dq1 + b[0, 1] * dq2 + c[0] * u0
    out[k + 2] = x[o + 3]
    out[k + 3] = -a[1] * math.sin(x[o + 2]) + b[1, 0] * dq1 + b[1, 1] * dq2 + c[1] * u1


@njit(cache=True, inline="always")
def arms_signals(t, x, zhat, mask, P, z, cin):
    """``z = (y_p, y_r, u_f, u_c)`` and the controller input, for the arms (8 + 2 + 2 signals)."""
    a, c, ff = P[0], P[2], P[3]
    for k in range(4):
        z[k] = x[k]
        z[4 + k] = x[4 + k]
    m = cin.size - FLOW_MEMO                          # the memo (nqcs.kernels.fast.FLOW_MEMO): 10 of its entries
    v = ff[0] * memo_sin(cin, m, ff[1] * t)           # u_f: two arrivals at one instant share it
    z[8] = v
    z[9] = v
    for k in range(8):
        cin[k] = zhat[k] if mask[k] else z[k]
    for i in range(2):
        # the held angles change at an arrival of their own network only: their sines are remembered
        p1, p2, r1, r2 = cin[2 * i], cin[2 * i + 1], cin[4 + 2 * i], cin[4 + 2 * i + 1]
        z[10 + i] = (a[i] * (memo_sin(cin, m + 2 + 4 * i, p1) - memo_sin(cin, m + 4 + 4 * i, r1)) - (p1 - r1)
                     - (p2 - r2)) / c[i]


@njit(cache=True, inline="always")
def arms_rhs(t, x, zhat, mask, P, dx, z, cin):
    """Flow map of the arms' closed loop when both ``u_c`` entries are networked.

    A networked ``u_c`` acts on the plant through its held value alone (eq 14), so the
    live controller output is not needed here (a separate function keeps this path free of
    the call that would otherwise slow it down five-fold).
    """
    a, b, c, ff = P[0], P[1], P[2], P[3]
    v = ff[0] * memo_sin(cin, cin.size - FLOW_MEMO, ff[1] * t)      # RK4's two mid-point stages share it
    u0 = zhat[10] + (zhat[8] if mask[8] else v)
    u1 = zhat[11] + (zhat[9] if mask[9] else v)
    _arms_f(a, b, c, x, 0, u0, u1, dx, 0)
    _arms_f(a, b, c, x, 4, v, v, dx, 4)


@njit(cache=True, inline="always")
def arms_rhs_live(t, x, zhat, mask, P, dx, z, cin):
    """Flow map of the arms' closed loop when some ``u_c`` entry reaches the plant directly."""
    arms_signals(t, x, zhat, mask, P, z, cin)
    a, b, c = P[0], P[1], P[2]
    u0 = (zhat[10] if mask[10] else z[10]) + (zhat[8] if mask[8] else z[8])
    u1 = (zhat[11] if mask[11] else z[11]) + (zhat[9] if mask[9] else z[9])
    _arms_f(a, b, c, x, 0, u0, u1, dx, 0)
    _arms_f(a, b, c, x, 4, z[8], z[9], dx, 4)
