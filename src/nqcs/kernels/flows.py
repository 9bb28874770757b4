"""The compiled engine's flows of eq (14) for a model of callables (:func:`sig_with`, :func:`rhs_with`), and the
helpers a fused flow uses (:func:`memo_sin`) or the kernel needs (:func:`keep_alive`)."""
from __future__ import annotations

import math

from numba import njit

from . import _nbfuncs as nbf
from ._borrow import borrowed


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
