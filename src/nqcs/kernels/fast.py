"""The compiled engine: the reference engine's semantics in one numba loop.

Same events in the same order, the same jumps and the same decisions as
:mod:`nqcs.kernels.reference` (whose docstring states the semantics); the
kernel is written once against packed arrays and integer codes:

* protocols: 0 Round-Robin, 1 Try-Once-Discard, 2 a user protocol (``hsel``);
* triggers: 0 time-triggered, 1 the paper's ETM (eq 25), 2 a user trigger (``hgam``);
  the ETM's ``W``: 0 ``NormW(channels)``, 1 ``WeightedW(omega, channels)``, 2 a user W
  (``hw``); its ``phi``: 0 ``TrackingErrorPhi()``, 1 a user phi (``hphi``);
* quantizers: 0 none, 1 :class:`~nqcs.quantizers.UniformQuantizer`, 2 a user quantizer (``hq``).

The codes are declared by the components themselves (their ``code`` class attribute,
:mod:`nqcs.compile.pack`). User pieces enter through five hook functions generated for the
model (:mod:`nqcs.kernels.generated`), each dispatching on the network (or node) index to the
user's compiled function, with ``HP`` the per-piece ``(layout, self)`` arguments and ``S`` the
protocols' state slots; kernels without user pieces get the no-op hooks below.

The closed loop enters through two compiled functions, ``sig(t, x, zhat,
mask, P, z, cin)`` and ``rhs(t, x, zhat, mask, P, dx, z, cin)``: a registered
fused pair (the paper's robot arms, :mod:`nqcs.compile.registry`), the linear
family, or :func:`sig_with`/:func:`rhs_with` calling the compiled twins of the
model's callables. :func:`nqcs.compile.pack.prepare` packs a model and chooses
(or says why a model cannot be compiled, :class:`~nqcs.compile.pack.NotCompilable`,
and the front door then falls back to the reference engine with a warning).

Compiled code is cached on disk (``cache=True``; kernels for user functions in
nqcs's cache folder, :mod:`nqcs.kernels.generated`).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
from numba import njit
from numba.core.errors import NumbaExperimentalFeatureWarning

from ..errors import Status
from . import _nbfuncs as nbf
from ._borrow import borrowed

__all__ = ["rhs_with", "sig_with", "TABLES", "ROWS", "EVENTS"]

#: The order of the packed per-network / per-node tables in the kernel's ``tab`` argument
#: (:func:`nqcs.compile.pack.prepare` fills them by name; the driver passes them in this order).
TABLES = ("gidx", "g_off", "nd_lo", "nd_hi", "nd_off", "q_kind", "q_n", "q_m", "z_omega", "z_min", "z_out", "proto",
          "trig", "t_gamma", "t_rho", "t_lam", "t_omega", "w_code", "w_mu", "phi_code", "eta_p", "eta_r", "eta_off",
          "pair_p", "pair_r", "pair_off", "tau0", "w_q", "wq_off")
#: The stored rows (``R``) and the event log (``E``), in the kernel's order.
ROWS = ("t", "j", "x", "zhat", "e", "z", "mu", "tau", "kappa", "b", "m")
EVENTS = ("t", "j", "network", "kind", "node", "transmitted", "gamma", "saturated")

warnings.filterwarnings("ignore", category=NumbaExperimentalFeatureWarning)

#: The last ``FLOW_MEMO`` entries of ``cin`` (the scratch vector the flow functions get) belong to a registered
#: fused flow (:func:`nqcs.compile.registry.register_flow`), NaN at the start of every run: room to remember a
#: value it computed (``sin`` of an argument it sees again, at RK4's two mid-point stages, or of a held value
#: that has not changed), never read by the kernel. A flow keys each entry by its exact argument (:func:`memo_sin`).
FLOW_MEMO = 16

#: ``info``, the kernel's small float vector shared with the driver: [0] time reached, [1] jumps, [2] the
#: network of an error, [3] max |eta|, [4]-[6] sizes (controller input, n_y, n_u), [7] cancel (set by the
#: caller), [8] progress time, [9] a protocol's bad node; from ``_INFO_COUNTS`` on, per network ``i`` three
#: counts of the event log: samples, transmissions and saturations (``[_INFO_COUNTS + 3 i + k]``)
_INFO_COUNTS = 10

_TINY = np.finfo(float).tiny
_HUGE = np.finfo(float).max
# what the kernel returns (the front door turns 1 into result.status, the others into errors)
# the kernel's return codes: nqcs.errors.Status, as plain integers for numba
_K_OK, _K_DIVERGED, _K_ORDER, _K_SIGNAL, _K_GAMMA, _K_CANCEL, _K_NODE = (
    int(Status.SUCCESS), int(Status.DIVERGED), int(Status.EVENT_ORDER), int(Status.NONFINITE_SIGNAL),
    int(Status.NONFINITE_GAMMA), int(Status.CANCELLED), int(Status.INVALID_NODE))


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
    """``mu qbar(z / mu)`` with a user quantizer (``hq``), the rules of :func:`nqcs.quantizers.zoom_quantize`."""
    if mu < _TINY:
        for k in range(lo, hi):
            out[k] = z[k]
        return False
    s2 = 0.0
    for k in range(lo, hi):
        s2 += z[k] * z[k]
    sat = math.sqrt(s2) > rng_m * mu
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
        raise ValueError("nqcs-shape: quantizer")
    for k in range(lo, hi):
        if math.isnan(q[k - lo]):
            raise ValueError("nqcs-shape: quantizer-nan")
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


# ---------------------------------------------------------------------------------------------
# The hybrid loop, written once; inlined into one kernel per family of closed loops (below).

# ---------------------------------------------------------------------------------------------
# the generic closed loop: calls the compiled twins of the seven callables
# (pf, ph, rf, rh, fh, cf, ch) = plant dynamics/output, reference dynamics/output, feedforward output,
# controller dynamics/output, each in the in-place form f(t, x, u, p, out) (a function that returns its
# value is wrapped by the generated module, which checks the length); Q = (their seven packed params, dims).
# Nothing is allocated per call: the outputs are written straight into z = (y_p, y_r, u_f, u_c) and into dx,
# the inputs come from the scratch vector cin = (y^_p, y^_r | u = 0 | u_p | u_f), 2 n_y + 3 n_u entries.
# The functions come as arguments: from a generated module's attributes (nqcs.kernels.generated).
@njit(inline="always")
def sig_with(ph, rh, fh, ch, t, x, zhat, mask, Q, z, cin):
    # the kernel's arrays outlive this call: borrowed, so that neither they nor their slices are counted
    # around every call of a user function (about 6 ns an array and call; kernels._borrow)
    x, zhat, mask, z, cin = borrowed((x, zhat, mask, z, cin))
    dims = Q[7]
    n_p, n_r, n_y, n_u = dims[0], dims[1], dims[3], dims[4]
    xp = x[:n_p]
    xr = x[n_p:n_p + n_r]
    xc = x[n_p + n_r:]
    o = 2 * n_y
    zu = cin[o:o + n_u]
    for k in range(n_u):
        zu[k] = 0.0
    ph(t, xp, zu, Q[1], z[:n_y])
    for k in range(n_u):
        zu[k] = 0.0
    rh(t, xr, zu, Q[3], z[n_y:o])
    fh(t, zu[:0], xr, Q[4], z[o:o + n_u])
    for k in range(n_y):
        cin[k] = zhat[k] if mask[k] else z[k]
        cin[n_y + k] = zhat[n_y + k] if mask[n_y + k] else z[n_y + k]
    ch(t, xc, cin[:o], Q[6], z[o + n_u:o + 2 * n_u])


@njit(inline="always")
def rhs_with(pf, ph, rf, rh, fh, cf, ch, t, x, zhat, mask, Q, dx, z, cin):
    # the flow needs a live signal only where it is not networked: dims[5] says which outputs are read
    # (1: y_p, 2: y_r, 4: u_c; nqcs.compile.pack.flow_needs); the others are held (zhat) during flows.
    # u_f is always live: it drives the reference.
    x, zhat, mask, dx, z, cin = borrowed((x, zhat, mask, dx, z, cin))     # as in sig_with
    dims = Q[7]
    n_p, n_r, n_y, n_u, need = dims[0], dims[1], dims[3], dims[4], dims[5]
    xp = x[:n_p]
    xr = x[n_p:n_p + n_r]
    xc = x[n_p + n_r:]
    o = 2 * n_y
    zu = cin[o:o + n_u]
    if need & 1:
        for k in range(n_u):
            zu[k] = 0.0
        ph(t, xp, zu, Q[1], z[:n_y])
    if need & 2:
        for k in range(n_u):
            zu[k] = 0.0
        rh(t, xr, zu, Q[3], z[n_y:o])
    fh(t, zu[:0], xr, Q[4], z[o:o + n_u])
    for k in range(o):
        cin[k] = zhat[k] if mask[k] else z[k]
    if need & 4:
        ch(t, xc, cin[:o], Q[6], z[o + n_u:o + 2 * n_u])
    ou = o + n_u
    u = cin[ou:ou + n_u]
    uf = cin[ou + n_u:ou + 2 * n_u]
    for k in range(n_u):
        u[k], uf[k] = nbf.plant_input(zhat, z, mask, n_y, n_u, k)
    pf(t, xp, u, Q[0], dx[:n_p])
    rf(t, xr, uf, Q[2], dx[n_p:n_p + n_r])
    cf(t, xc, cin[:o], Q[5], dx[n_p + n_r:])


# ---------------------------------------------------------------------------------------------

@njit
def keep_alive(a):
    """Nothing: a use of ``a`` that keeps it alive until here (its borrowed copies are used before)."""


@njit(inline="always")
def memo_sin(cin, k, arg):
    """``sin(arg)``, remembered in ``cin[k]`` (the argument) and ``cin[k + 1]`` (its sine): computed again only
    for another argument. Keyed by the argument's value and sign, so that ``-0.0`` and ``0.0`` (whose sines
    differ in sign) are never mixed up; a NaN never matches. The same double as ``math.sin(arg)``."""
    if cin[k] == arg and math.copysign(1.0, cin[k]) == math.copysign(1.0, arg):
        return cin[k + 1]
    v = math.sin(arg)
    cin[k] = arg
    cin[k + 1] = v
    return v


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


#: The token :mod:`nqcs.kernels.generated` replaces by ``True`` (the kernel ``kernel_rk45``) or ``False``
#: (``kernel``, RK4 only): numba prunes the untaken branch before typing, so a kernel for RK4 never compiles
#: the Dormand-Prince flow (about 1.5 s of a cold compile).
_WITH_RK45 = True
_STATIC_NX = 0


# The hybrid loop as *source*: never compiled here. Every kernel module (nqcs.kernels.generated) contains
# this body as its own ``kernel`` function, the seven functions it calls bound there: one function for
# numba to type and LLVM to optimise, where a wrapper calling a compiled body made LLVM optimise and emit
# the body twice (once for the body, once again linked into the wrapper: about 2 s of a cold compile).
def _kernel_body(rhs, sig, hw, hphi, hgam, hsel, hq, P, HP, S, n_p, n_r, mask, x, zhat, mu, opts, tab, sched, R, E,
                 underflow, info):
    """The hybrid loop of eq (13); fills the row and event buffers; returns ``(n_rows, n_events, status)``.

    ``opts = (t_final, max_step, max_norm, store_every, method, rtol, atol)`` (method 0: RK4 in equal steps
    of at most ``max_step``; 1: Dormand-Prince 5(4) with ``rtol``/``atol``, steps at most ``max_step``); ``tab``: the tables named in :data:`TABLES`;
    ``sched = (sampling instants, arrival instants, offsets per network)``; ``R`` and ``E``: the buffers
    named in :data:`ROWS` and :data:`EVENTS`. ``info`` holds ``(-, -, -, -, 2 n_y, n_y, n_u)`` on entry
    and receives ``t, j`` and ``max |eta|`` in entries 0, 1 and 3 (the network of an error in 2).
    """
    t_final, max_step, max_norm, store_every, method, rtol, atol = opts
    # the caller's arrays outlive the call: used borrowed (kernels._borrow), so that no path out of the loop
    # (a break, the return) counts references to each of them; that was most of the kernel's LLVM code
    tab, sched, R, E = borrowed((tab, sched, R, E))
    mu, underflow, info, S = borrowed((mu, underflow, info, S))
    (gidx, g_off, nd_lo, nd_hi, nd_off, q_kind, q_n, q_m, z_omega, z_min, z_out, proto, trig, t_gamma, t_rho, t_lam,
     t_omega, w_code, w_mu, phi_code, eta_p, eta_r, eta_off, pair_p, pair_r, pair_off, tau0, w_q, wq_off) = tab
    times, arrivals, s_off = sched
    R_t, R_j, R_x, R_zh, R_e, R_z, R_mu, R_tau, R_kap, R_b, R_m = R
    E_t, E_j, E_net, E_kind, E_node, E_tx, E_gam, E_sat = E
    N = g_off.size - 1
    # the state's length: fixed where the kernel's flow fixes it (a registered fused flow; the generated text
    # has its value for the constant, so that RK4's loops have a constant length), else the array's
    nx = x.size if _STATIC_NX == 0 else _STATIC_NX
    nz = zhat.size
    # the work arrays of the flows: RK4 stages k1-k4 and xt, the Dormand-Prince stages K and xn (method 1), the
    # signal vector z and cin, the controller input (y^_p, y^_r) and then the generic flow's scratch. They live
    # until the kernel returns (`work` is read there) and are used borrowed (kernels._borrow), as are the
    # caller's arrays: an inlined rk4(...) binds its 14 arrays anew per flow, and numba cannot prune the
    # reference-count pairs of those bindings across the step loop (about a tenth of the paper's case)
    # then the scratch of the arguments of user pieces (z, e, mu, m and a protocol's errors of one network:
    # filled anew at each call, never allocated per event)
    work = (np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.empty((7, nx)), np.empty(nx),
            np.empty(nz), np.empty(int(info[4]) + FLOW_MEMO), np.empty(nz), np.empty(nz), np.empty(mu.size),
            np.empty(nz), np.empty(mu.size))
    k1, k2, k3, k4, xt, K, xn, z, cin, zb, eb, mb, mmb, errb = borrowed(work)
    for k in range(cin.size - FLOW_MEMO, cin.size):        # a fused flow's memo (FLOW_MEMO): empty at the start
        cin[k] = math.nan
    x, zhat, mask = borrowed((x, zhat, mask))
    # the loop's own state, kept alive with `work` and used borrowed too
    own = (np.full(1, np.nan),         # hbox: the step carried across events (method 1)
           np.zeros(nz),               # m_all
           np.zeros(N, np.int64),      # kidx: next sampling instant
           np.zeros(N, np.int64),      # bb
           np.zeros(N, np.int64),      # kap
           np.full(N, np.nan),         # tlast
           np.empty(N),                # taus
           np.zeros(N, np.int64),      # fl_node
           np.zeros(N, np.bool_),      # fl_tx
           np.zeros(N, np.bool_),      # fl_sat
           np.zeros(nz),               # payload: per global index, the in-flight quantized values
           np.empty(nz), np.empty(nz), np.empty(nz))       # ei, zi, pay_loc
    hbox, m_all, kidx, bb, kap, tlast, taus, fl_node, fl_tx, fl_sat, payload, ei, zi, pay_loc = borrowed(own)
    # the network-local arguments of user pieces, (re)made only where one is called (an assignment in the
    # loop on the other path would cost a refcount pair per event)
    z_loc = e_loc = mu_loc = m_loc = np.empty(0)
    t = 0.0
    j = np.int64(0)                    # not the literal 0: _store is typed once, not once per literal
    n_rows = np.int64(0)
    n_ev = 0
    calls = 0
    last_kept = False
    max_eta = 0.0
    status = 0
    track = n_p == n_r                 # |x_p - x_r|; else |y_p - y_r| (SimulationResult.eta)
    n_y = int(info[5])

    # a point is stored at the start, after every flow and after every jump (three call sites);
    # z is recomputed only when (t, x, zhat) changed since the last time (z_ok). The three sites
    # stay written out: a helper cannot be inlined here (the family wrappers call this function
    # with *args, which numba's inliner refuses), and a called helper doubled the run time (before the
    # arrays were borrowed; not measured since).
    sig(t, x, zhat, mask, P, z, cin)
    # zhat0 = "exact" arrives as NaN: the held outputs take the live ones, then u_c and u_f are computed from
    # them here, with this engine's own arithmetic, so that e(0, 0) = 0 exactly (not to rounding)
    exact = False
    for k in range(nz):
        if math.isnan(zhat[k]):
            exact = True
            if k < 2 * int(info[5]):
                zhat[k] = z[k]
    if exact:
        sig(t, x, zhat, mask, P, z, cin)
        for k in range(nz):
            if math.isnan(zhat[k]):
                zhat[k] = z[k]
        sig(t, x, zhat, mask, P, z, cin)
    z_ok = True
    for i in range(N):
        taus[i] = tau0[i] + t
    s2 = 0.0
    if track:
        for k in range(n_p):
            dlt = x[k] - x[n_p + k]
            s2 += dlt * dlt
    else:                                 # y_p - y_r where the states differ
        if not z_ok:
            sig(t, x, zhat, mask, P, z, cin)
            z_ok = True
        for k in range(n_y):
            dlt = z[k] - z[n_y + k]
            s2 += dlt * dlt
    max_eta = max(max_eta, math.sqrt(s2))
    _store(n_rows, t, j, x, zhat, z, mask, mu, taus, kap, bb, m_all, R_t, R_j, R_x, R_zh, R_e, R_z, R_mu,
           R_tau, R_kap, R_b, R_m)
    n_rows += 1
    calls = 1
    last_kept = True

    while True:
        # next event: earliest time; arrivals before samplings; then network index
        te = math.inf
        kind = 0
        inet = 0
        for i in range(N):
            if bb[i] == 1:
                ti = arrivals[s_off[i] + kidx[i] - 1]     # exact: never after the next sample
                ki = 1
            elif kidx[i] < s_off[i + 1] - s_off[i]:
                ti = times[s_off[i] + kidx[i]]
                ki = 0
            else:
                ti = math.inf
                ki = 0
            if ti < te or (ti == te and ki > kind):
                te = ti
                kind = ki
                inet = i
        if te < t:
            status = _K_ORDER
            break
        t_stop = min(te, t_final)
        if t_stop > t:
            if method == 0:
                tt, ok = rk4(rhs, sig, P, mask, t, t_stop, x, zhat, max_step, max_norm, k1, k2, k3, k4, xt, z, cin,
                             nx)
            elif not _WITH_RK45:               # never taken: the driver runs method 1 with kernel_rk45
                tt, ok = t, False
            else:
                tt, ok = rk45(rhs, P, mask, t, t_stop, x, zhat, hbox, rtol, atol, max_step, max_norm, K, xt, xn, z,
                              cin)
            t = tt
            z_ok = False
            # store after the flow (the timers only where a point is stored)
            s2 = 0.0
            if track:
                for k in range(n_p):
                    dlt = x[k] - x[n_p + k]
                    s2 += dlt * dlt
            else:                                 # y_p - y_r where the states differ
                if not z_ok:
                    sig(t, x, zhat, mask, P, z, cin)
                    z_ok = True
                for k in range(n_y):
                    dlt = z[k] - z[n_y + k]
                    s2 += dlt * dlt
            max_eta = max(max_eta, math.sqrt(s2))
            keep = store_every > 0 and calls % store_every == 0
            calls += 1
            last_kept = keep
            if keep:
                for i in range(N):
                    taus[i] = (tau0[i] + t) if math.isnan(tlast[i]) else t - tlast[i]
                if not z_ok:
                    sig(t, x, zhat, mask, P, z, cin)
                    z_ok = True
                _store(n_rows, t, j, x, zhat, z, mask, mu, taus, kap, bb, m_all, R_t, R_j, R_x, R_zh, R_e, R_z,
                       R_mu, R_tau, R_kap, R_b, R_m)
                n_rows += 1
            if not ok:
                status = 1
                break
        if te > t_final:
            break
        j += 1
        i = inet
        g0, g1 = g_off[i], g_off[i + 1]
        n0, n1 = nd_off[i], nd_off[i + 1]
        if not z_ok:
            sig(t, x, zhat, mask, P, z, cin)
            z_ok = True
        for q in range(g1 - g0):
            zi[q] = z[gidx[g0 + q]]
            ei[q] = zhat[gidx[g0 + q]] - zi[q]
        if kind == 0:
            bad_signal = False
            for q in range(g1 - g0):
                if not (math.isfinite(zi[q]) and math.isfinite(ei[q])):
                    bad_signal = True
            if bad_signal:                         # a NaN/inf signal at a sampling instant: an error, never a guess
                status = _K_SIGNAL
                info[2] = i
                break
            # ---- G_1i: protocol, trigger, quantization, stored update ------------------------
            ng = g1 - g0
            if proto[i] == 0:
                node = kap[i] % (n1 - n0)
            elif proto[i] == 1:
                node = 0
                best = -1.0
                for l in range(n1 - n0):
                    s2 = 0.0
                    for q in range(nd_lo[n0 + l], nd_hi[n0 + l]):
                        s2 += ei[q] * ei[q]
                    nrm = math.sqrt(s2)
                    if nrm > best:
                        best = nrm
                        node = l
            else:                                  # a user protocol, given |e^i_k| per node
                errs = errb[:n1 - n0]
                for l in range(n1 - n0):
                    s2 = 0.0
                    for q in range(nd_lo[n0 + l], nd_hi[n0 + l]):
                        s2 += ei[q] * ei[q]
                    errs[l] = math.sqrt(s2)
                node = hsel(i, S, kap[i], errs, HP)
                if node < 0 or node >= n1 - n0:
                    status = _K_NODE
                    info[2] = i
                    info[9] = node
                    break
            if trig[i] == 2 or (trig[i] == 1 and (w_code[i] == 2 or phi_code[i] == 1)):
                z_loc = zb[:ng]                    # the network-local arguments of a user piece: copies
                e_loc = eb[:ng]
                mu_loc = mb[:n1 - n0]
                m_loc = mmb[:ng]
                for q in range(ng):
                    z_loc[q] = zi[q]
                    e_loc[q] = ei[q]
                    m_loc[q] = m_all[gidx[g0 + q]]
                for q in range(n1 - n0):
                    mu_loc[q] = mu[n0 + q]
            if trig[i] == 0:
                gamma = math.inf
            elif trig[i] == 2:
                gamma = hgam(i, z_loc, e_loc, mu_loc, m_loc, kap[i], HP)
            else:                                  # the paper's ETM, eq (25): gamma W^2 - rho lambda phi
                if w_code[i] == 2:
                    w = hw(i, e_loc, mu_loc, m_loc, kap[i], HP)
                else:
                    # the squared norm of the selected errors: e_eta = e_p - e_r (pack: only where selected),
                    # then the other selected channels (pack: w_q)
                    w2 = 0.0
                    for q in range(eta_off[i], eta_off[i + 1]):
                        ep = ei[eta_p[q]] if eta_p[q] >= 0 else 0.0
                        er = ei[eta_r[q]] if eta_r[q] >= 0 else 0.0
                        w2 += (ep - er) * (ep - er)
                    for k in range(wq_off[i], wq_off[i + 1]):
                        w2 += ei[w_q[k]] * ei[w_q[k]]
                    mu2 = 0.0
                    if w_mu[i]:
                        for l in range(n1 - n0):
                            mu2 += mu[n0 + l] * mu[n0 + l]
                    if w_code[i] == 0:
                        w = math.sqrt(w2 + mu2)                             # NormW
                    else:
                        w = t_omega[i] * math.sqrt(w2) + math.sqrt(mu2)     # WeightedW: omega |e_sel| + |mu|
                if phi_code[i] == 1:
                    ph = hphi(i, z_loc, HP)
                else:
                    ph = 0.0
                    for q in range(pair_off[i], pair_off[i + 1]):
                        dv = zi[pair_p[q]] - zi[pair_r[q]]
                        ph += dv * dv
                gamma = t_gamma[i] * w * w - t_rho[i] * t_lam[i] * ph
                if not (math.isfinite(w) and math.isfinite(ph)):
                    gamma = math.nan             # PaperETM.evaluate: a non-finite W or phi decides nothing
            if math.isnan(gamma):                  # the trigger cannot decide: an error, not "do not send"
                status = _K_GAMMA
                info[2] = i
                break
            tx = gamma >= 0.0
            lo, hi = nd_lo[n0 + node], nd_hi[n0 + node]
            if q_kind[n0 + node] == 2:
                sat = _quantize_user(hq, n0 + node, q_m[n0 + node], mu[n0 + node], zi, lo, hi, pay_loc, HP)
            else:
                sat = _quantize(q_kind[n0 + node], q_n[n0 + node], q_m[n0 + node], mu[n0 + node], zi, lo, hi,
                                pay_loc)
            if tx:
                for q in range(g1 - g0):
                    m_all[gidx[g0 + q]] = 0.0
                for q in range(lo, hi):
                    m_all[gidx[g0 + q]] = pay_loc[q] - zhat[gidx[g0 + q]]
                kap[i] += 1
            for q in range(lo, hi):
                payload[gidx[g0 + q]] = pay_loc[q]
            bb[i] = 1
            tlast[i] = t
            kidx[i] += 1
            fl_node[i] = node
            fl_tx[i] = tx
            fl_sat[i] = sat
            E_gam[n_ev] = gamma
            # the counts of the log (logged just below, on every path from here): the front door's
            # diagnostics read them instead of the log (which has gone cold in the cache by now)
            info[_INFO_COUNTS + 3 * i] += 1.0
            if tx:
                info[_INFO_COUNTS + 3 * i + 1] += 1.0
            if sat:
                info[_INFO_COUNTS + 3 * i + 2] += 1.0
        else:
            # ---- G_2i: held values, zoom update (eq 8), M_2i, b_i = 0 ------------------------
            node = fl_node[i]
            tx = fl_tx[i]
            sat = fl_sat[i]
            if tx:
                for q in range(nd_lo[n0 + node], nd_hi[n0 + node]):
                    zhat[gidx[g0 + q]] = payload[gidx[g0 + q]]
                z_ok = False
            under = False
            for l in range(n1 - n0):
                if q_kind[n0 + l] != 0:
                    if sat and l == node and not math.isnan(z_out[n0 + l]):
                        mu[n0 + l] = mu[n0 + l] * z_out[n0 + l]
                    else:
                        mu[n0 + l] = max(z_omega[n0 + l] * mu[n0 + l], z_min[n0 + l])
                    if mu[n0 + l] < _TINY:
                        under = True
            if under and math.isnan(underflow[i]):
                underflow[i] = t
            for q in range(g1 - g0):
                g = gidx[g0 + q]
                m_all[g] = -(ei[q] + m_all[g])
            bb[i] = 0
            E_gam[n_ev] = math.nan
        E_t[n_ev] = t
        E_j[n_ev] = j
        E_net[n_ev] = i
        E_kind[n_ev] = kind
        E_node[n_ev] = node
        E_tx[n_ev] = tx
        E_sat[n_ev] = sat
        n_ev += 1
        if (n_ev & 4095) == 0:
            info[8] = t                                # progress, read by the caller's thread
            if info[7] != 0.0:                         # Ctrl-C in the caller: stop within ~4096 events
                status = _K_CANCEL
                break
        # store after the jump. |eta| is not taken again: a jump leaves x and t, so x_p - x_r and the outputs
        # y(t, x) are those of the point before it, already in max_eta
        keep = store_every > 0 and calls % store_every == 0
        calls += 1
        last_kept = keep
        if keep:
            for ii in range(N):
                taus[ii] = (tau0[ii] + t) if math.isnan(tlast[ii]) else t - tlast[ii]
            if not z_ok:
                sig(t, x, zhat, mask, P, z, cin)
                z_ok = True
            _store(n_rows, t, j, x, zhat, z, mask, mu, taus, kap, bb, m_all, R_t, R_j, R_x, R_zh, R_e, R_z, R_mu,
                   R_tau, R_kap, R_b, R_m)
            n_rows += 1
    if not last_kept:
        for i in range(N):
            taus[i] = (tau0[i] + t) if math.isnan(tlast[i]) else t - tlast[i]
        if not z_ok:
            sig(t, x, zhat, mask, P, z, cin)
        _store(n_rows, t, j, x, zhat, z, mask, mu, taus, kap, bb, m_all, R_t, R_j, R_x, R_zh, R_e, R_z, R_mu,
               R_tau, R_kap, R_b, R_m)
        n_rows += 1
    info[0] = t
    info[1] = j
    info[3] = max_eta
    keep_alive(work)
    keep_alive(own)
    return n_rows, n_ev, status
