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

This module holds the loop (:func:`_kernel_body`, as source) and its tables; the pieces it calls live in
:mod:`~nqcs.kernels.steps` (RK4, Dormand-Prince), :mod:`~nqcs.kernels.flows` (the flows of a model of
callables) and :mod:`~nqcs.kernels.hooks` (no-op hooks, quantizers, the stored row).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
from numba.core.errors import NumbaExperimentalFeatureWarning

from ..errors import Status
from ._borrow import borrowed
# the pieces the kernel body calls, each in its module (the names stay readable here: the generated kernel
# modules import what the body reads from this module, and user code reads fast.memo_sin)
from .flows import keep_alive, memo_sin, rhs_with, sig_with  # noqa: F401
from .hooks import (_Q_NAN, _Q_SHAPE, _TINY, _quantize, _quantize_user, _store, as_f64, no_gamma,  # noqa: F401
                    no_phi, no_quant, no_select, no_w)
from .steps import rk4, rk45  # noqa: F401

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
#: caller), [8] progress time, [9] a protocol's bad node or a quantizer's fault (``_Q_SHAPE``, ``_Q_NAN``, plus
#: 4 times its node);
#: from ``_INFO_COUNTS`` on, per network ``i`` three counts of the event log: samples, transmissions and
#: saturations (``[_INFO_COUNTS + 3 i + k]``)
_INFO_COUNTS = 10

# what the kernel returns (the front door turns 1 into result.status, the others into errors)
# the kernel's return codes: nqcs.errors.Status, as plain integers for numba
_K_OK, _K_DIVERGED, _K_ORDER, _K_SIGNAL, _K_GAMMA, _K_CANCEL, _K_NODE, _K_QUANT = (
    int(Status.SUCCESS), int(Status.DIVERGED), int(Status.EVENT_ORDER), int(Status.NONFINITE_SIGNAL),
    int(Status.NONFINITE_GAMMA), int(Status.CANCELLED), int(Status.INVALID_NODE), int(Status.QUANTIZER_FAULT))


#: The token :mod:`nqcs.kernels.generated` replaces by ``True`` (the kernel ``kernel_rk45``) or ``False``
#: (``kernel``, RK4 only): numba prunes the untaken branch before typing, so a kernel for RK4 never compiles
#: the Dormand-Prince flow (about 1.5 s of a cold compile).
_WITH_RK45 = True
_STATIC_NX = 0
#: The tokens of the user pieces' branches, one per role (a user protocol, trigger, W, phi, quantizer): a
#: kernel of its own (:mod:`nqcs.kernels.generated`) replaces each by ``True`` only where the model has a piece
#: of that role, the shared kernel's ``kernel``/``kernel_rk45`` all by ``True`` and its ``_lean`` entries (for
#: models without user pieces: :func:`nqcs.compile.pack.prepare` chooses them) all by ``False``. numba prunes the
#: untaken branches before typing: about a tenth of the shared kernel's cold compile, and in a kernel with a
#: user W only, 2-5 % of its run time (the branches of the other roles, kept, cost that on the paper's case).
_USER_SEL = True
_USER_GAM = True
_USER_W = True
_USER_PHI = True
_USER_Q = True
#: the tokens above, in the order of :data:`nqcs.kernels.generated.ROLE_TOKENS`
USER_TOKENS = ("_USER_SEL", "_USER_GAM", "_USER_W", "_USER_PHI", "_USER_Q")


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
            elif not _USER_SEL:                    # never taken: such a kernel runs RR and TOD only
                node = 0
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
            if ((_USER_GAM and trig[i] == 2)
                    or (_USER_W and trig[i] == 1 and w_code[i] == 2)
                    or (_USER_PHI and trig[i] == 1 and phi_code[i] == 1)):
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
            elif _USER_GAM and trig[i] == 2:
                gamma = hgam(i, z_loc, e_loc, mu_loc, m_loc, kap[i], HP)
            else:                                  # the paper's ETM, eq (25): gamma W^2 - rho lambda phi
                if _USER_W and w_code[i] == 2:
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
                if _USER_PHI and phi_code[i] == 1:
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
            if _USER_Q and q_kind[n0 + node] == 2:
                qs = _quantize_user(hq, n0 + node, q_m[n0 + node], mu[n0 + node], zi, lo, hi, pay_loc, HP)
                if qs > 1:                         # the user quantizer's fault (_Q_SHAPE, _Q_NAN), and its node
                    status = _K_QUANT
                    info[2] = i
                    info[9] = qs + 4 * node
                    break
                sat = qs == 1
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
