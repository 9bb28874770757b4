"""The reference engine: the hybrid model (13) simulated as written, in plain NumPy.

Readable first; every compiled engine must reproduce its event log.

Semantics
---------
* **Flows** (eq 14): ``x = (x_p, x_r, x_c)`` integrates with the held values
  ``zhat``, ``mu`` and ``m`` constant; timers grow at rate one. Every flow ends
  exactly at the next event time, known in advance from the timing laws.
* **Sampling jump** ``G_1i`` (``b_i = 0``, ``tau_i = h``): the protocol picks
  node ``l`` from ``kappa_i`` and ``|e^i_k|``; the trigger gives ``Gamma_i``; the
  node's signals are quantized, ``mu^i_l qbar(z/mu^i_l)``; if ``Gamma_i >= 0``
  the update ``m_i = z_bar - zhat`` is stored on node ``l``'s entries and
  ``kappa_i += 1`` (else ``m_i`` is kept); ``b_i = 1``, ``tau_i = 0``.
* **Arrival jump** ``G_2i`` (``b_i = 1``, ``tau_i = delay``): if that sample was
  transmitted, node ``l``'s held values become the quantized sample; every
  ``mu`` of the network is updated by its zoom (``Omega mu``, eq 8);
  ``m_i = -(e_i + m_i)`` (``M_2i``); ``b_i = 0``. A node without quantizer
  has ``mu = 0`` throughout.
* **Coinciding events** are separate jumps in the order: earlier time first;
  at equal times arrivals before samplings; then ascending network index.
  An arrival at ``tau = h`` therefore precedes the next sampling of its network.
* Events at ``t <= t_final`` are processed; the run ends with a flow to ``t_final``.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import STATUS_DIVERGED, STATUS_SUCCESS, NQCSError, PieceReturnError
from ..compile.evaluate import _split, divergence_message as _divergence_message, nonfinite_message, rhs, signals  # noqa: F401
from ..quantizers import zoom_quantize

__all__ = ["run", "signals", "rhs", "SAMPLE", "ARRIVAL", "nonfinite_message"]

ARRIVAL = 1
SAMPLE = 0
_TINY = np.finfo(float).tiny


def _rk4(model, t0, t1, x, zhat, max_step, max_norm):
    n = max(1, math.ceil((t1 - t0) / max_step - 1e-9))
    dt = (t1 - t0) / n
    for k in range(n):
        t = t0 + k * dt
        k1 = rhs(model, t, x, zhat)
        k2 = rhs(model, t + dt / 2, x + dt / 2 * k1, zhat)
        k3 = rhs(model, t + dt / 2, x + dt / 2 * k2, zhat)
        k4 = rhs(model, t + dt, x + dt * k3, zhat)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        tk = t1 if k == n - 1 else t0 + (k + 1) * dt
        if _bad(x, max_norm):
            return tk, x, False
    return t1, x, True


def _rk45(model, t0, t1, x, zhat, hbox, rtol, atol, max_step, max_norm):
    """Dormand-Prince 5(4) from ``t0`` to exactly ``t1``, as :func:`nqcs.kernels.fast.rk45` (the same operations in
    the same order, sums left to right); ``hbox[0]`` is the step carried across events (NaN: choose one)."""
    from .steps import (_A21, _A31, _A32, _A41, _A42, _A43, _A51, _A52, _A53, _A54, _A61, _A62, _A63, _A64, _A65, _B1,
                       _B3, _B4, _B5, _B6, _C2, _C3, _C4, _C5, _E1, _E3, _E4, _E5, _E6, _E7)

    def f(t, y):
        return rhs(model, t, y, zhat)

    def rms(v):
        return math.sqrt(sum((v * v).tolist()) / v.size)

    k1 = f(t0, x)
    h = hbox[0]
    if math.isnan(h):
        sc = atol + np.abs(x) * rtol
        d0, d1 = rms(x / sc), rms(k1 / sc)
        h0 = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        h0 = min(h0, t1 - t0)
        k2 = f(t0 + h0, x + h0 * k1)
        d2 = rms((k2 - k1) / sc) / h0
        h1 = max(1e-6, h0 * 1e-3) if (d1 <= 1e-15 and d2 <= 1e-15) else (0.01 / max(d1, d2)) ** (1 / 5)
        h = min(100 * h0, h1)
    t, rejected = t0, False
    while t < t1:
        h = min(h, max_step)
        if h < 1e-14 * max(abs(t), 1.0):
            return t, x, False
        last = t + h >= t1 or t1 - (t + h) < 1e-12 * (t1 - t0)
        hs = t1 - t if last else h
        k2 = f(t + _C2 * hs, x + hs * (_A21 * k1))
        k3 = f(t + _C3 * hs, x + hs * (_A31 * k1 + _A32 * k2))
        k4 = f(t + _C4 * hs, x + hs * (_A41 * k1 + _A42 * k2 + _A43 * k3))
        k5 = f(t + _C5 * hs, x + hs * (_A51 * k1 + _A52 * k2 + _A53 * k3 + _A54 * k4))
        k6 = f(t + hs, x + hs * (_A61 * k1 + _A62 * k2 + _A63 * k3 + _A64 * k4 + _A65 * k5))
        xn = x + hs * (_B1 * k1 + _B3 * k3 + _B4 * k4 + _B5 * k5 + _B6 * k6)
        k7 = f(t + hs, xn)
        sc = atol + np.maximum(np.abs(x), np.abs(xn)) * rtol
        err = rms(hs * (_E1 * k1 + _E3 * k3 + _E4 * k4 + _E5 * k5 + _E6 * k6 + _E7 * k7) / sc)
        if err < 1.0:
            fac = 10.0 if err == 0.0 else min(10.0, 0.9 * err ** -0.2)
            if rejected:
                fac = min(1.0, fac)
            t = t1 if last else t + hs
            x, k1 = xn, k7
            if _bad(x, max_norm):
                hbox[0] = h
                return t, x, False
            h = max(hs * fac, h) if last else hs * fac
            rejected = False
        else:
            h = hs * max(0.2, 0.9 * err ** -0.2)
            rejected = True
    hbox[0] = h
    return t1, x, True


def _dop853(model, t0, t1, x, zhat, rtol, atol, max_norm):
    from scipy.integrate import solve_ivp

    sol = solve_ivp(lambda t, y: rhs(model, t, y, zhat), (t0, t1), x, method="DOP853", rtol=rtol, atol=atol)
    x = sol.y[:, -1]
    return (t1, x, not _bad(x, max_norm)) if sol.success else (sol.t[-1], x, False)


def _bad(x, max_norm):
    return not np.all(np.isfinite(x)) or float(np.max(np.abs(x), initial=0.0)) > max_norm


class _Net:
    """Run-time state of one network (explicit, never stored in the components)."""

    def __init__(self, spec, times, arrivals, mu_all):
        self.spec = spec
        self.times, self.arrivals = times, arrivals
        self.k = 0                      # index of the next sampling instant
        self.b = 0
        self.kappa = 0
        self.t_last = None              # last sampling instant
        self.proto = spec.network.protocol.init_state(spec.n_nodes)
        self.mu = mu_all[spec.mu_offset: spec.mu_offset + spec.n_nodes]   # view
        self.inflight = None            # (node, transmitted, payload, saturated)
        self.underflow_t = None

    def next_event(self):
        if self.b == 1:
            return self.arrivals[self.k - 1], ARRIVAL      # exact instants: never after the next sample
        if self.k < len(self.times):
            return self.times[self.k], SAMPLE
        return math.inf, SAMPLE

    def tau(self, t):
        return (self.spec.network.tau0 + t) if self.t_last is None else t - self.t_last


def run(model, t_final, x0, zhat0, schedules, *, method="rk4", max_step=1e-3, rtol=1e-10, atol=1e-12,
        max_norm=1e8, progress=None, store_every=1):
    """Simulate ``model`` on ``[0, t_final]``; return a dict of raw arrays (see :mod:`nqcs.results`).

    ``schedules``: per network ``(sampling instants, arrival instants)``
    (:func:`nqcs.timing.arrival_times`).

    ``store_every``: ``1`` keeps every point of the hybrid time domain, ``k > 1``
    every ``k``-th, ``0`` only the first; the final point is always kept. The
    largest tracking error ``max |x_p - x_r|`` is taken over every point, kept
    or not.
    """
    nets = []
    # a node without quantizer has no zoom: its mu is 0 for ever (it does not enter W_i)
    mu = np.array([z.mu0 if q is not None else 0.0 for spec in model.nets
                   for z, q in zip(spec.zooms, spec.quantizers)], dtype=float)
    for spec, (times, arrivals) in zip(model.nets, schedules):
        nets.append(_Net(spec, times, arrivals, mu))
    x = np.array(x0, dtype=float)
    zhat = np.array(zhat0, dtype=float)
    m_all = np.zeros(model.n_z)
    t, j = 0.0, 0
    rows, ev = [], []
    status, message = STATUS_SUCCESS, "reached t_final"
    calls = [0, False, 0.0]          # store() calls, was the last one kept, max |eta|
    track = model.n_p == model.n_r

    def store(t, j, force=False):
        if track:
            d = x[:model.n_p] - x[model.n_p:model.n_p + model.n_r]
        else:                            # the states differ: y_p - y_r (SimulationResult.eta), at every point
            zz, _ = signals(model, t, x, zhat)
            d = zz[:model.n_y] - zz[model.n_y:2 * model.n_y]
        calls[2] = max(calls[2], math.sqrt(float(d @ d)))
        keep = force or (calls[0] == 0) or (store_every > 0 and calls[0] % store_every == 0)
        calls[0] += 1
        calls[1] = keep
        if not keep:
            return
        z, _ = signals(model, t, x, zhat)
        zh = np.where(model.mask, zhat, z)
        rows.append((t, j, x.copy(), zh, zh - z, z, mu.copy(), [n.tau(t) for n in nets],
                     [n.kappa for n in nets], [n.b for n in nets], m_all.copy()))

    hbox = [math.nan]                # rk45: the step carried across events

    def flow(t0, t1):
        nonlocal x
        if method == "rk4":
            tt, x, ok = _rk4(model, t0, t1, x, zhat, max_step, max_norm)
        elif method == "rk45":
            tt, x, ok = _rk45(model, t0, t1, x, zhat, hbox, rtol, atol, max_step, max_norm)
        else:
            tt, x, ok = _dop853(model, t0, t1, x, zhat, rtol, atol, max_norm)
        return tt, ok

    store(t, j)
    last_report = 0.0
    while True:
        te, kind, i = min((n.next_event() + (k,) for k, n in enumerate(nets)), key=lambda e: (e[0], -e[1], e[2]))
        if te < t:  # pragma: no cover - excluded by timing.schedule (Assumption 2)
            raise NQCSError(f"event at t={te!r} precedes the current time t={t!r}: an arrival came after the "
                            "next sampling instant")
        t_stop = min(te, t_final)
        if t_stop > t:
            tt, ok = flow(t, t_stop)
            t = tt
            store(t, j)
            if not ok:
                status = STATUS_DIVERGED
                message = _divergence_message(model, x, t, j, max_norm)
                break
        if te > t_final:
            break
        j += 1
        net = nets[i]
        if kind == SAMPLE:
            ev.append(_sample(model, net, t, j, x, zhat, m_all))
        else:
            ev.append(_arrival(model, net, t, j, x, zhat, m_all))
        store(t, j)
        if progress is not None and t - last_report >= 0.01 * t_final:
            progress(t)
            last_report = t
    if not calls[1]:                 # the final point is always kept
        calls[0] -= 1
        store(t, j, force=True)
    if progress is not None:
        progress(t)
    return {
        "rows": rows, "events": ev, "status": status, "message": message,
        "mu_underflow": [n.underflow_t for n in nets], "max_eta": calls[2],
    }


def _local_e(model, spec, t, x, zhat):
    z, _ = signals(model, t, x, zhat)
    zi = z[spec.gidx]
    return zi, zhat[spec.gidx] - zi


def _sample(model, net, t, j, x, zhat, m_all):
    """Jump G_1i: protocol, trigger, quantization, stored update (eq 16)."""
    spec = net.spec
    zi, ei = _local_e(model, spec, t, x, zhat)
    bad = np.flatnonzero(~(np.isfinite(zi) & np.isfinite(ei)))
    if bad.size:
        k = int(bad[0])
        raise ValueError(nonfinite_message(spec.network, t, False, f" ({spec.layout.signals[k]} = {float(zi[k])!r}, "
                                                                   f"its network-induced error {float(ei[k])!r})"))
    sl = spec.layout.node_slices
    node_err = np.array([np.linalg.norm(ei[s]) for s in sl])
    node, net.proto = spec.network.protocol.checked_select(net.proto, net.kappa, node_err)
    m_i = m_all[spec.gidx]
    # copies, as the compiled engine passes: a trigger (or its W, phi) that writes into its arguments
    # changes nothing the engine reads after it (zi is quantized below)
    try:
        out = spec.network.trigger.evaluate(zi.copy(), ei.copy(), net.mu.copy(), m_i, net.kappa, spec.layout)
    except PieceReturnError as err:                   # PaperETM's checks of W and phi (a user's error passes)
        raise PieceReturnError(f"network '{spec.network.name}', t={float(t)!r}: {err}") from None
    try:
        if isinstance(out, (bool, np.bool_)) or getattr(out, "dtype", None) == np.bool_:
            raise TypeError                  # a decision, not Gamma_i: False would read as 0 >= 0, "transmit"
        gamma = float(out)
    except (TypeError, ValueError):
        is_bool = isinstance(out, (bool, np.bool_)) or getattr(out, "dtype", None) == np.bool_
        raise TypeError(f"network '{spec.network.name}': trigger {type(spec.network.trigger).__name__} returned "
                        f"{out!r} at t={float(t)!r}; evaluate must return one number, Gamma_i (eq 25)"
                        + (", not a bool (the sample is sent iff Gamma_i >= 0)" if is_bool else "")) from None
    if math.isnan(gamma):
        raise ValueError(nonfinite_message(spec.network, t, True))
    tx = bool(gamma >= 0.0)                                  # Upsilon(Gamma_i)
    payload, sat = zoom_quantize(spec.quantizers[node], net.mu[node], zi[sl[node]])
    if tx:
        upd = np.zeros(len(spec.gidx))
        upd[sl[node]] = payload - zhat[spec.gidx][sl[node]]   # m_i = h_i(kappa_i, e_i) - e_i
        m_all[spec.gidx] = upd
        net.kappa += 1
    net.b = 1
    net.t_last = t
    net.k += 1
    net.inflight = (node, tx, payload, sat)
    return (t, j, spec.index, SAMPLE, node, tx, gamma, sat)


def _arrival(model, net, t, j, x, zhat, m_all):
    """Jump G_2i: held values, zoom update (eq 8), M_2i, b_i = 0 (eq 17)."""
    spec = net.spec
    node, tx, payload, sat = net.inflight
    _, ei = _local_e(model, spec, t, x, zhat)
    if tx:
        zhat[spec.gidx[spec.layout.node_slices[node]]] = payload
    for l, zm in enumerate(spec.zooms):
        if spec.quantizers[l] is not None:
            net.mu[l] = zm.update(net.mu[l], sat and l == node)
    quantized = np.array([q is not None for q in spec.quantizers])
    if net.underflow_t is None and np.any(quantized & (net.mu < _TINY)):
        net.underflow_t = float(t)
    m_all[spec.gidx] = -(ei + m_all[spec.gidx])           # M_2i = -e_i - m_i
    net.b = 0
    net.inflight = None
    return (t, j, spec.index, ARRIVAL, node, tx, math.nan, sat)
