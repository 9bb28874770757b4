"""The paper's robot arms written as a user would: plain Python functions, nothing registered.

Used by ``bench.py`` for ``generic_user_s`` (every piece a user function, the compiled engine's
generic path) and ``user_w_s`` (only W a user function, beside the built-in ``NormW``).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

import nqcs


def dynamics(t, x, u, p):
    a, b, c = p["a"], p["b"], p["c"]
    dq1 = x[0] - x[2]
    dq2 = x[1] - x[3]
    return np.array([x[1], -a[0] * math.sin(x[0]) + b[0] * dq1 + b[1] * dq2 + c[0] * u[0],
                     x[3], -a[1] * math.sin(x[2]) + b[2] * dq1 + b[3] * dq2 + c[1] * u[1]])


def output(t, x, u, p):
    return x.copy()


def controller(t, x, u, p):
    a, c = p["a"], p["c"]
    out = np.empty(2)
    for i in range(2):
        p1, p2, r1, r2 = u[2 * i], u[2 * i + 1], u[4 + 2 * i], u[5 + 2 * i]
        out[i] = (a[i] * (math.sin(p1) - math.sin(r1)) - (p1 - r1) - (p2 - r2)) / c[i]
    return out


def feedforward(t, x, u, p):
    v = p["amp"][0] * math.sin(p["freq"][0] * t)
    return np.array([v, v])


def norm_w(e, mu, m, kappa, b, layout):
    """eq (33)'s W = |(e_eta, e_r, mu)|, as NormW(("eta", "r", "mu")) computes it."""
    ee = nqcs.e_eta(e, layout)
    er = e[layout.yr]
    return math.sqrt(np.sum(ee * ee) + np.sum(er * er) + np.sum(mu * mu))


def with_user_w(sysm, w=None):
    """``sysm`` with each network's W replaced by ``w`` (default :func:`norm_w`)."""
    nets = [dataclasses.replace(n, trigger=dataclasses.replace(n.trigger, W=w or norm_w)) for n in sysm.networks]
    return nqcs.NetworkedSystem(plant=sysm.plant, controller=sysm.controller, networks=nets,
                                reference=sysm.reference, feedforward=sysm.feedforward)


def all_user(sysm, w=None):
    """``sysm`` (the example) with every piece a user function: plant, reference, controller, feedforward and W
    (``w``, default :func:`norm_w`)."""
    from nqcs.examples.robot_arms import Params

    pr = Params()
    params = {"a": np.array(pr.a), "b": np.array(pr.b).ravel(), "c": np.array(pr.c),
              "amp": np.array([pr.uf_amplitude]), "freq": np.array([pr.uf_frequency])}
    plant = nqcs.System(4, 2, 4, dynamics=dynamics, output=output, params=params, name="arms (user)")
    ctrl = nqcs.System(0, 8, 2, output=controller, params=params, name="controller (user)")
    ff = nqcs.System(0, 4, 2, output=feedforward, params=params, name="feedforward (user)")
    user = with_user_w(sysm, w)
    return nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=user.networks, feedforward=ff)


def norm_w_loops(e, mu, m, kappa, b, layout):
    """The same W written with loops (no temporary arrays)."""
    s = 0.0
    for k in range(layout.eta_p.size):
        d = (e[layout.eta_p[k]] if layout.eta_p[k] >= 0 else 0.0) - (e[layout.eta_r[k]] if layout.eta_r[k] >= 0 else 0.0)
        s += d * d
    for k in layout.yr:
        s += e[k] * e[k]
    for k in range(mu.size):
        s += mu[k] * mu[k]
    return math.sqrt(s)
