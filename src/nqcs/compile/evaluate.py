"""Model-level evaluation shared by both engines and the front door: the signals and flow of eq (14),
and the messages for a run that goes wrong. The reference engine integrates with these; the
compiled engine has numba twins of them (:mod:`nqcs.kernels.fast`), checked against these by the
conformance tests.
"""
from __future__ import annotations

import numpy as np

__all__ = ["signals", "rhs", "nonfinite_message", "divergence_message"]


def _split(model, x):
    a, b = model.n_p, model.n_p + model.n_r
    return x[:a], x[a:b], x[b:]


def signals(model, t, x, zhat):
    """Full signal vector ``z`` at ``(t, x)`` and the controller input ``(y_p^, y_r^)``.

    ``zhat`` holds the received values of the networked entries; direct
    entries take the live value.
    """
    sysm = model.system
    xp, xr, xc = _split(model, x)
    syp, syr, suf, suc = model.slices
    yp = sysm.plant.h(t, xp, np.zeros(model.n_u))
    yr = sysm.reference.h(t, xr, np.zeros(model.n_u))
    uf = sysm.feedforward.h(t, np.empty(0), xr)
    m = model.mask
    cin = np.concatenate((np.where(m[syp], zhat[syp], yp), np.where(m[syr], zhat[syr], yr)))
    uc = sysm.controller.h(t, xc, cin)
    return np.concatenate((yp, yr, uf, uc)), cin


def rhs(model, t, x, zhat):
    """Flow map of ``x = (x_p, x_r, x_c)`` with the held values frozen (eq 14)."""
    sysm = model.system
    xp, xr, xc = _split(model, x)
    z, cin = signals(model, t, x, zhat)
    _, _, suf, suc = model.slices
    zh = np.where(model.mask, zhat, z)
    u = zh[suc] + zh[suf]                       # the plant receives u^ = u_c^ + u_f^
    return np.concatenate((sysm.plant.f(t, xp, u), sysm.reference.f(t, xr, z[suf]), sysm.controller.f(t, xc, cin)))


def nonfinite_message(network, t: float, gamma: bool, detail: str = "") -> str:
    """The error for a NaN/inf signal (``gamma=False``) or a NaN ``Gamma_i`` at a sampling instant (both engines)."""
    t = float(t)
    if gamma:
        return (f"network '{network.name}': trigger {type(network.trigger).__name__} returned Gamma = NaN at the "
                f"sampling instant t={t!r}{detail}; a NaN cannot decide a transmission (eq 25: sent iff Gamma >= 0)"
                + ("; the paper's ETM gives NaN when its W or phi is not finite (Assumptions 5 and 7)"
                   if type(network.trigger).__name__ == "PaperETM" else ""))
    return (f"network '{network.name}': a signal it carries is not finite at the sampling instant t={t!r}{detail} "
            "while the states are; the protocol and the trigger cannot use it (check the output functions)")


def divergence_message(model, x, t, j, max_norm):
    bad = ~np.isfinite(x)
    k = int(np.flatnonzero(bad)[0]) if bad.any() else int(np.argmax(np.abs(x)))
    what = "is not finite" if bad.any() else f"exceeds max_norm={max_norm:g} (|value|={abs(x[k]):.3g})"
    return f"diverged at t={t:.6g}, j={j}: state {model.state_labels[k]} {what}"
