"""The compiled engine's jump pieces: the no-op hooks of kernels without user pieces, the quantizers of
eq (6) (built-in and user), and the stored row; called or inlined by the kernel (:mod:`nqcs.kernels.fast`)."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_TINY = np.finfo(float).tiny
#: a user quantizer's fault, in ``info[9]`` with the status ``QUANTIZER_FAULT``: another length than its
#: input, NaN for a finite input (:func:`_quantize_user`)
_Q_SHAPE, _Q_NAN = 2, 3


# -- the no-op hooks of kernels without user pieces ------------------------------------------------------------
# (cached: an index entry typed on a user piece's fields names its class, which nqcs.compile.pieces rebuilds by name)
@njit(cache=True)
def no_w(i, e, mu, m, kappa, HP):
    return 0.0


@njit(cache=True)
def no_phi(i, z, HP):
    return 0.0


@njit(cache=True)
def no_gamma(i, z, e, mu, m, kappa, HP):
    return 0.0


@njit(cache=True)
def no_select(i, S, kappa, errs, HP):
    return 0


@njit(cache=True)
def no_quant(nd, v, HP):
    return v


@njit(cache=True)
def as_f64(a):
    """A user quantizer's answer as a new float64 array (ints and views welcome)."""
    out = np.empty(a.size)
    for k in range(a.size):
        out[k] = a[k]
    return out


@njit(cache=True)
def _quantize(kind, n_err, rng_m, mu, z, lo, hi, out):
    """``mu qbar(z / mu)`` of z[lo:hi] into out[lo:hi]; returns saturation (eq 6, Assumption 4)."""
    d = hi - lo
    if kind == 0 or mu < _TINY:         # no quantizer, or mu underflowed: z passes unchanged, no saturation
        for k in range(lo, hi):
            out[k] = z[k]
        return False
    s2 = 0.0
    for k in range(lo, hi):
        s2 += z[k] * z[k]
    sat = math.sqrt(s2) > rng_m * mu
    finite = True
    for k in range(lo, hi):
        if not math.isfinite(z[k] / mu):
            finite = False
    if not finite:
        for k in range(lo, hi):
            out[k] = z[k]
        return sat
    step = 2.0 * n_err / math.sqrt(d)
    levels = np.ceil(rng_m / step) if math.isfinite(rng_m) else 0.0  # float: z / mu may exceed int64
    for k in range(lo, hi):
        v = z[k] / mu
        q = np.ceil(abs(v) / step - 0.5)
        q = q if v > 0 else (-q if v < 0 else 0.0)
        if math.isfinite(rng_m):
            q = min(max(q, -levels), levels)
        out[k] = mu * (q * step) if math.isfinite(q) else z[k]   # beyond the float range: step negligible
    return sat


@njit(inline="always")
def _quantize_user(hq, nd, rng_m, mu, z, lo, hi, out, HP):
    """``mu qbar(z / mu)`` with a user quantizer (``hq``), the rules of :func:`nqcs.quantizers.zoom_quantize`.

    Returns 1 for a saturated node, else 0; a fault of the user's quantizer is a code, not an exception
    (``_Q_SHAPE``: another length than its input, ``_Q_NAN``: NaN for a finite input), which the kernel
    turns into ``Status.QUANTIZER_FAULT``. A ``raise`` in the kernel had cost 0.8 s of its compile: numba
    writes the release of every live value at each place an exception can leave the kernel.
    """
    if mu < _TINY:
        for k in range(lo, hi):
            out[k] = z[k]
        return 0
    s2 = 0.0
    for k in range(lo, hi):
        s2 += z[k] * z[k]
    sat = 1 if math.sqrt(s2) > rng_m * mu else 0
    v = np.empty(hi - lo)
    finite = True
    for k in range(lo, hi):
        v[k - lo] = z[k] / mu
        if not math.isfinite(v[k - lo]):
            finite = False
    if not finite:
        for k in range(lo, hi):
            out[k] = z[k]
        return sat
    q = hq(nd, v, HP)
    if q.size != hi - lo:
        return _Q_SHAPE
    for k in range(lo, hi):
        if math.isnan(q[k - lo]):
            return _Q_NAN
        o = mu * q[k - lo]
        out[k] = o if math.isfinite(o) else z[k]
    return sat


@njit(cache=True)
def _store(i_row, t, j, x, zhat, z, mask, mu, taus, kap, bb, m_all, R_t, R_j, R_x, R_zh, R_e, R_z, R_mu, R_tau,
           R_kap, R_b, R_m):
    R_t[i_row] = t
    R_j[i_row] = j
    for k in range(x.size):
        R_x[i_row, k] = x[k]
    for k in range(z.size):
        zh = zhat[k] if mask[k] else z[k]
        R_zh[i_row, k] = zh
        R_e[i_row, k] = zh - z[k]
        R_z[i_row, k] = z[k]
        R_m[i_row, k] = m_all[k]
    for k in range(mu.size):
        R_mu[i_row, k] = mu[k]
    for k in range(taus.size):
        R_tau[i_row, k] = taus[k]
        R_kap[i_row, k] = kap[k]
        R_b[i_row, k] = bb[k]
