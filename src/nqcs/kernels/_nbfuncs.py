"""Compiled twins of nqcs's built-in callables (numba, cached on disk).

The twins of the generic flow have the in-place signature ``f(t, x, u, p, out)``
(nothing allocated per call), with ``p`` the packed parameters produced by
:mod:`nqcs.compile.pack`. The arithmetic follows the Python originals operation
by operation, so that both engines agree to rounding.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.typed import Dict

__all__ = ["lin_into", "zeros_into", "plant_input", "linear_signals", "linear_rhs"]


@njit(cache=True)
def lin_into(t, x, u, p, out):
    """``out = M x + N u`` with ``p = (M, N)`` (the twin of :class:`nqcs.systems.LinearMap`, in place)."""
    M, N = p
    for i in range(M.shape[0]):
        s = 0.0
        for k in range(M.shape[1]):
            s += M[i, k] * x[k]
        for k in range(N.shape[1]):
            s += N[i, k] * u[k]
        out[i] = s


@njit(cache=True)
def zeros_into(t, x, u, p, out):
    """A zero output (the default zero feedforward), or the dynamics of a static system (``out`` empty)."""
    for i in range(out.size):
        out[i] = 0.0


# -- linear closed loops (every piece a LinearMap): P = (Ap, Bp, Cp, Ar, Br, Cr, Nf, Ac, Bc, Cc, Dc, dims) ----
@njit(cache=True, inline="always")
def _matvec_add(M, v, out, off, acc):
    """out[off + i] (+)= sum_k M[i, k] v[k]."""
    for i in range(M.shape[0]):
        s = 0.0
        for k in range(M.shape[1]):
            s += M[i, k] * v[k]
        if acc:
            out[off + i] += s
        else:
            out[off + i] = s


@njit(cache=True, inline="always")
def plant_input(zhat, z, mask, n_y, n_u, k):
    """``(u^_k, u_f,k)``: the k-th plant input ``u^ = u_c^ + u_f^`` (held where networked) and the live ``u_f``."""
    a = 2 * n_y + n_u + k
    b = 2 * n_y + k
    return (zhat[a] if mask[a] else z[a]) + (zhat[b] if mask[b] else z[b]), z[b]


@njit(cache=True, inline="always")
def linear_signals(t, x, zhat, mask, P, z, cin):
    Cp, Cr, Nf, Cc, Dc, dims = P[2], P[5], P[6], P[9], P[10], P[11]
    n_p, n_r, n_y, n_u = dims[0], dims[1], dims[3], dims[4]
    _matvec_add(Cp, x[:n_p], z, 0, False)
    _matvec_add(Cr, x[n_p:n_p + n_r], z, n_y, False)
    _matvec_add(Nf, x[n_p:n_p + n_r], z, 2 * n_y, False)
    for k in range(2 * n_y):
        cin[k] = zhat[k] if mask[k] else z[k]
    _matvec_add(Cc, x[n_p + n_r:], z, 2 * n_y + n_u, False)
    _matvec_add(Dc, cin, z, 2 * n_y + n_u, True)


@njit(cache=True, inline="always")
def linear_rhs(t, x, zhat, mask, P, dx, z, cin):
    Ap, Bp, Ar, Br, Ac, Bc, dims = P[0], P[1], P[3], P[4], P[7], P[8], P[11]
    n_p, n_r, n_y, n_u = dims[0], dims[1], dims[3], dims[4]
    linear_signals(t, x, zhat, mask, P, z, cin)
    _matvec_add(Ap, x[:n_p], dx, 0, False)
    _matvec_add(Ar, x[n_p:n_p + n_r], dx, n_p, False)
    for k in range(n_u):                       # + B_p u^ + B_r u_f, without a temporary array
        u, uf = plant_input(zhat, z, mask, n_y, n_u, k)
        for i in range(n_p):
            dx[i] += Bp[i, k] * u
        for i in range(n_r):
            dx[n_p + i] += Br[i, k] * uf
    _matvec_add(Ac, x[n_p + n_r:], dx, n_p + n_r, False)
    _matvec_add(Bc, cin, dx, n_p + n_r, True)


# -- typed parameter dictionaries for user functions, built in cached code ------------------------
# numba's typed.Dict compiles its methods in every process when filled from Python (about 4 s here);
# filled inside these cached functions it costs a cache load instead.
@njit(cache=True)
def scalar_dict(keys, vals):
    d = Dict.empty(types.unicode_type, types.float64)
    for i in range(len(keys)):
        d[keys[i]] = vals[i]
    return d


@njit(cache=True)
def array1_dict(keys, vals):
    d = Dict.empty(types.unicode_type, types.float64[:])
    for i in range(len(keys)):
        d[keys[i]] = vals[i]
    return d


@njit(cache=True)
def array2_dict(keys, vals):
    d = Dict.empty(types.unicode_type, types.float64[:, :])
    for i in range(len(keys)):
        d[keys[i]] = vals[i]
    return d


@njit(cache=True)
def empty_dict():
    return Dict.empty(types.unicode_type, types.float64)
