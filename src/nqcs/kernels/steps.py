"""The compiled engine's integrators: RK4 in equal steps (:func:`rk4`, inlined into the kernel) and the
Dormand-Prince 5(4) pair with error control (:func:`rk45`), each flow ending exactly on the next event."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_HUGE = np.finfo(float).max


@njit(cache=True, inline="always")
def _bad(x, max_norm):
    m = 0.0
    for k in range(x.size):
        v = x[k]
        if not math.isfinite(v):
            return True
        if abs(v) > m:
            m = abs(v)
    return m > max_norm


@njit(inline="always")
def rk4(rhs, sig, P, mask, t0, t1, x, zhat, max_step, max_norm, k1, k2, k3, k4, xt, z, cin, nx):
    """RK4 in equal steps of at most ``max_step`` from ``t0`` to ``t1``; returns ``(t reached, ok)``.
    ``nx``: the state's length (a compile-time constant where the kernel knows it)."""
    n = max(1, math.ceil((t1 - t0) / max_step - 1e-9))
    dt = (t1 - t0) / n
    # _bad's test, in the update loop: |v| <= lim fails exactly for a non-finite v or |v| > max_norm
    lim = max_norm if max_norm < math.inf else _HUGE
    ok = True
    tk = t1
    # the steps after a bad one are skipped, not left: a loop with an early exit ran this flow ~20% slower
    for k in range(n):
        if ok:
            t = t0 + k * dt
            rhs(t, x, zhat, mask, P, k1, z, cin)
            for i in range(nx):
                xt[i] = x[i] + dt / 2 * k1[i]
            rhs(t + dt / 2, xt, zhat, mask, P, k2, z, cin)
            for i in range(nx):
                xt[i] = x[i] + dt / 2 * k2[i]
            rhs(t + dt / 2, xt, zhat, mask, P, k3, z, cin)
            for i in range(nx):
                xt[i] = x[i] + dt * k3[i]
            rhs(t + dt, xt, zhat, mask, P, k4, z, cin)
            for i in range(nx):
                v = x[i] + dt / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
                x[i] = v
                ok = ok & (abs(v) <= lim)
            if not ok:
                tk = t1 if k == n - 1 else t0 + (k + 1) * dt
    return tk, ok


# -- Dormand-Prince 5(4): error-controlled steps, every flow ending exactly at the next event -------------
# (the coefficients and the step-size rule of Dormand & Prince 1980 / Hairer, Norsett & Wanner II.4, as in
# SciPy's RK45; nqcs.kernels.reference._rk45 is the same algorithm operation by operation)
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
_E1, _E3, _E4, _E5, _E6, _E7 = -71 / 57600, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40


# rk45, _store and _quantize are called, not inlined: the kernel is about 15 % faster to compile (the two
# cached ones are compiled once for every family), and with borrowed arrays a call counts no references, so the
# run time is unchanged (measured: the paper's case, events-only and full storage, RK4 and RK45)
@njit(nogil=True)
def rk45(rhs, P, mask, t0, t1, x, zhat, hbox, rtol, atol, max_step, max_norm, K, xt, xn, z, cin):
    """Integrate from ``t0`` to exactly ``t1``; ``hbox[0]``: the step carried across events (NaN: choose one).

    Returns ``(t reached, ok)``; ``ok`` is False when the state diverged or the step size underflowed.
    """
    nx = x.size
    k1, k2, k3, k4, k5, k6, k7 = K[0], K[1], K[2], K[3], K[4], K[5], K[6]
    rhs(t0, x, zhat, mask, P, k1, z, cin)
    h = hbox[0]
    if math.isnan(h):                          # the first flow: Hairer's starting step (SciPy's select_initial_step)
        d0 = 0.0
        d1 = 0.0
        for i in range(nx):
            sc = atol + abs(x[i]) * rtol
            q0 = x[i] / sc
            q1 = k1[i] / sc
            d0 += q0 * q0
            d1 += q1 * q1
        d0 = math.sqrt(d0 / nx)
        d1 = math.sqrt(d1 / nx)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        h0 = min(h0, t1 - t0)
        for i in range(nx):
            xt[i] = x[i] + h0 * k1[i]
        rhs(t0 + h0, xt, zhat, mask, P, k2, z, cin)
        d2 = 0.0
        for i in range(nx):
            sc = atol + abs(x[i]) * rtol
            q2 = (k2[i] - k1[i]) / sc
            d2 += q2 * q2
        d2 = math.sqrt(d2 / nx) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** (1 / 5)
        h = min(100 * h0, h1)
    t = t0
    rejected = False
    while t < t1:
        h = min(h, max_step)
        if h < 1e-14 * max(abs(t), 1.0):
            return t, False                    # the step size underflowed: the flow cannot go on
        last = t + h >= t1 or t1 - (t + h) < 1e-12 * (t1 - t0)
        hs = t1 - t if last else h
        for i in range(nx):
            xt[i] = x[i] + hs * (_A21 * k1[i])
        rhs(t + _C2 * hs, xt, zhat, mask, P, k2, z, cin)
        for i in range(nx):
            xt[i] = x[i] + hs * (_A31 * k1[i] + _A32 * k2[i])
        rhs(t + _C3 * hs, xt, zhat, mask, P, k3, z, cin)
        for i in range(nx):
            xt[i] = x[i] + hs * (_A41 * k1[i] + _A42 * k2[i] + _A43 * k3[i])
        rhs(t + _C4 * hs, xt, zhat, mask, P, k4, z, cin)
        for i in range(nx):
            xt[i] = x[i] + hs * (_A51 * k1[i] + _A52 * k2[i] + _A53 * k3[i] + _A54 * k4[i])
        rhs(t + _C5 * hs, xt, zhat, mask, P, k5, z, cin)
        for i in range(nx):
            xt[i] = x[i] + hs * (_A61 * k1[i] + _A62 * k2[i] + _A63 * k3[i] + _A64 * k4[i] + _A65 * k5[i])
        rhs(t + hs, xt, zhat, mask, P, k6, z, cin)
        for i in range(nx):
            xn[i] = x[i] + hs * (_B1 * k1[i] + _B3 * k3[i] + _B4 * k4[i] + _B5 * k5[i] + _B6 * k6[i])
        rhs(t + hs, xn, zhat, mask, P, k7, z, cin)
        err = 0.0
        for i in range(nx):
            sc = atol + max(abs(x[i]), abs(xn[i])) * rtol
            ei = hs * (_E1 * k1[i] + _E3 * k3[i] + _E4 * k4[i] + _E5 * k5[i] + _E6 * k6[i] + _E7 * k7[i])
            q = ei / sc
            err += q * q
        err = math.sqrt(err / nx)
        if err < 1.0:
            fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** -0.2)
            if rejected:
                fac = min(1.0, fac)
            t = t1 if last else t + hs
            for i in range(nx):
                x[i] = xn[i]
                k1[i] = k7[i]                  # first same as last
            if _bad(x, max_norm):
                hbox[0] = h
                return t, False
            # the step carried on: grown from the step taken, or the one proposed before it was cut to t1
            h = max(hs * fac, h) if last else hs * fac
            rejected = False
        else:
            h = hs * max(0.2, 0.9 * err ** -0.2)
            rejected = True
    hbox[0] = h
    return t1, True
