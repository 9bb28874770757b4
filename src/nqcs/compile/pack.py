"""Packing a model for the compiled engine: which kernel runs it, and its tables.

:func:`prepare` turns a :class:`~nqcs.compile.Model` into the packed arrays the kernel reads
(per network, per node: :data:`nqcs.kernels.fast.TABLES`) and chooses the kernel: the cached
linear family, or one generated for the model (:mod:`nqcs.kernels.generated`) around a
registered fused flow (:mod:`nqcs.compile.registry`) or the model's own functions, with the
user's W, phi, triggers, protocols and quantizers compiled into its hooks
(:mod:`nqcs.compile.pieces`). It raises :class:`NotCompilable`, naming the piece and numba's
reason, for what the compiled engine cannot run. Only this module sees both the model's
classes and the kernels.

Each built-in component declares its kernel code in its own class (``code``: protocols 0/1,
triggers 0/1, W 0/1, phi 0, quantizers 1); a subclass that does not declare one again is a user
piece, compiled from its own method, so that overriding ``select`` can never be ignored.
"""
from __future__ import annotations

import hashlib
import math
import os
import weakref
from pathlib import Path

import numpy as np

from ..kernels import _nbfuncs as nbf
from .memo import Memo

__all__ = ["NotCompilable", "prepare"]

_W_BITS = {"eta": 0, "p": 1, "r": 2, "c": 3, "f": 4, "mu": 5}


class NotCompilable(Exception):
    """The model (or one of its callables) cannot run in the compiled engine; ``str()`` says why."""



_USER_JIT = weakref.WeakKeyDictionary()   # the user's function object -> (its code digest, its numba dispatcher)


def _typed_params(params, where):
    """``params`` as a numba typed dict (built by cached code: nbf.*_dict), or NotCompilable naming the mix."""
    vals = list(params.values())
    keys = tuple(str(k) for k in params)
    if not vals:
        return nbf.empty_dict()
    if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in vals):
        return nbf.scalar_dict(keys, np.array([float(v) for v in vals]))
    arrs = [np.asarray(v) for v in vals]
    for nd, build in ((1, nbf.array1_dict), (2, nbf.array2_dict)):
        if all(a.ndim == nd and a.dtype.kind in "fiu" for a in arrs):
            return build(keys, tuple(np.ascontiguousarray(a, dtype=np.float64) for a in arrs))
    kinds = sorted({type(v).__name__ if np.ndim(v) == 0 else f"{np.ndim(v)}-d array" for v in vals})
    raise NotCompilable(f"{where}: params mix {', '.join(kinds)}; the compiled engine needs params whose values are "
                        "all scalars, all 1-d arrays or all 2-d arrays")


def _first_line(err) -> str:
    """The first meaningful line of a numba error (not "Failed in nopython mode pipeline ...")."""
    from .pieces import first_line

    return first_line(err)


def _has_file(fn) -> bool:
    import os

    f = getattr(getattr(fn, "__code__", None), "co_filename", "")
    return bool(f) and os.path.isfile(f)


def _twin(fn, system, role, what, n_x, n_u, n_out):
    """The compiled twin of one callable, its packed parameters, and whether it writes into ``out``.

    The generic flow calls every twin in the in-place form ``f(t, x, u, p, out)``: nqcs's own twins
    of a missing function, a zero output and a :class:`LinearMap` are written that way (nothing
    allocated per call); a user function or a registered twin returns its value, and the generated
    module (:mod:`nqcs.kernels.generated`) wraps it, checking the returned length.
    """
    from .registry import twin_of
    from ..networks import _static_zero
    from ..systems import LinearMap

    where = f"{role} '{system.name}' {what}"
    if fn is None or fn is _static_zero:
        return nbf.zeros_into, (np.zeros(0),), True
    if isinstance(fn, LinearMap):
        return nbf.lin_into, (np.ascontiguousarray(fn.M, float).reshape(n_out, n_x),
                              np.ascontiguousarray(fn.N, float).reshape(n_out, n_u)), True
    tw = twin_of(fn)
    if tw is not None:                       # a registered twin (nqcs.compile.registry)
        return tw.compiled, tw.pack(system.params), False
    # a user function: compile it with numba, then call it once to check that it compiles and its shape
    from ..kernels.generated import _code_digest
    from .model import params_key

    pk = params_key(system.params)
    # the digest of the function's code, closure cells and globals: numba freezes them when it compiles, so an
    # edited cell or global needs a new dispatcher (and a new check)
    digest = _code_digest([fn])
    key = None if pk is None else (fn, where, n_x, n_u, n_out, pk, digest)
    try:
        got = _TRIED.get(key) if key is not None else None
    except TypeError:
        key = got = None
    if got is not None:
        return got
    got = _twin_user(fn, system, where, n_x, n_u, n_out, digest)
    if key is not None:
        _TRIED[key] = got
    return got


_TRIED = Memo()   # (function, role, sizes, parameter values) -> its checked twin: each is tried once per process


def _twin_user(fn, system, where, n_x, n_u, n_out, digest):
    import numba

    try:
        dg, jf = _USER_JIT.get(fn, (None, None))
    except TypeError:
        dg = jf = None
    if jf is None or dg != digest:
        try:
            # cached next to the user's file, so a later process loads it (a function without a file,
            # typed interactively, is compiled without the cache)
            jf = numba.njit(fn, cache=_has_file(fn))
        except Exception as err:  # noqa: BLE001 - any failure means "cannot compile"
            raise NotCompilable(f"{where}: numba cannot compile {getattr(fn, '__qualname__', fn)!r}: {err}") from None
        try:
            _USER_JIT[fn] = (digest, jf)
        except TypeError:
            pass
    # params as a named tuple read by literal keys (nqcs.compile.params: no lookup per access); a function
    # that indexes them with a computed key gets numba's typed dict instead
    from numba.core.errors import TypingError

    from .params import params_tuple

    pt = params_tuple(system.params)
    out = None
    for p in ([pt] if pt is not None else []) + [None]:
        if p is None:
            p = _typed_params(system.params, where)
        try:
            out = jf(0.0, np.zeros(n_x), np.zeros(n_u), p)
            break
        except TypingError as err:
            if p is not pt:
                raise NotCompilable(f"{where}: numba cannot compile {getattr(fn, '__qualname__', fn)!r}: "
                                    f"{_first_line(err)}") from None
        except Exception as err:  # noqa: BLE001
            raise NotCompilable(f"{where}: numba cannot compile {getattr(fn, '__qualname__', fn)!r}: "
                                f"{_first_line(err)}") from None
    if not (isinstance(out, np.ndarray) and out.ndim == 1 and out.dtype.kind == "f"):
        kind = type(out).__name__ if not isinstance(out, np.ndarray) else f"an array of shape {out.shape}, {out.dtype}"
        raise NotCompilable(f"{where}: {getattr(fn, '__qualname__', fn)!r} returns {kind}; the compiled engine needs a "
                            "1-d float numpy array (e.g. np.array([...]))")
    if out.size != n_out:
        raise NotCompilable(f"{where}: compiled function returned {out.size} values, expected {n_out}")
    _check_reads(fn, jf, p, system, where, n_x, n_u)
    return jf, p, False


def _trial_points(n_x, n_u):
    """``(t, x, u)`` at which a user function is tried before a run: the origin and three fixed draws."""
    rng = np.random.default_rng(12345)
    return ((0.0, np.zeros(n_x), np.zeros(n_u)), (0.1, rng.standard_normal(n_x), rng.standard_normal(n_u)),
            (0.7, rng.standard_normal(n_x), rng.standard_normal(n_u)),
            (2.3, 3.0 * rng.standard_normal(n_x), 3.0 * rng.standard_normal(n_u)))


def _check_reads(fn, jf, p, system, where, n_x, n_u):
    """numba checks no bounds: a function that indexes past one of its arrays reads whatever lies there
    and goes on, where Python (the reference engine) raises ``IndexError``. Tried at the trial points,
    in Python and compiled: an ``IndexError`` of Python's that the compiled form does not raise makes the
    model NotCompilable (the compiled engine would give a wrong answer without a word). Only caught
    where a trial point reaches it. The far point (``3 N(0, 1)``) is left out here: a table indexed by the
    state may end where the run never goes."""
    for t, x, u in _trial_points(n_x, n_u)[:3]:
        try:
            with np.errstate(all="ignore"):
                fn(t, x.copy(), u.copy(), system.params)
        except IndexError as err:
            try:
                jf(t, x.copy(), u.copy(), p)
            except Exception:  # noqa: BLE001 - the compiled form fails too: its error shows in the run
                continue
            raise NotCompilable(f"{where}: {getattr(fn, '__qualname__', fn)!r} indexes past an array at t = {t:g} "
                                f"(Python: IndexError: {err}); numba checks no bounds, so the compiled engine "
                                "would read whatever lies there") from None
        except Exception:  # noqa: BLE001 - other run-time errors at a trial point are the run's business
            continue


_CHECKED: dict = {}     # (kernel module, k) -> whether its in-place form agreed with the returning one


def check_inplace(mod, trials):
    """The indices of the user functions that ``mod`` runs in their in-place form
    (:mod:`nqcs.compile.inplace`) and whose in-place form does not compile or disagrees with the
    function itself, at ``x = u = 0, t = 0`` and at three fixed points drawn once (``trials[k] = (numba
    form, params, n_x, n_u, n_out)``). Checked once per module and process; a later process loads both
    forms from numba's cache."""
    from numba.core.errors import NumbaError

    bad = []
    for k in getattr(mod, "INPLACE", ()):
        key = (mod.__name__, k)
        if key not in _CHECKED:
            jf, p, nx, nu, n_out = trials[k]
            ok = True
            for t, x, u in _trial_points(nx, nu):
                # the in-place form first: where it writes past out (IndexError: it is compiled with bounds
                # checks) the function itself would write past its own array, which is not called then
                out = np.full(n_out, -1.0)
                try:
                    getattr(mod, f"f{k}")(t, x.copy(), u.copy(), p, out)
                except NumbaError:
                    ok = False
                    break
                except IndexError:
                    continue
                except Exception:  # noqa: BLE001 - a run-time error at the trial point is compared, not raised
                    out = None
                try:
                    want = np.asarray(jf(t, x.copy(), u.copy(), p), float)
                except Exception:  # noqa: BLE001
                    want = None
                if (want is None) != (out is None) or (want is not None and not np.array_equal(want, out,
                                                                                             equal_nan=True)):
                    ok = False
                    break
            _CHECKED[key] = ok
        if not _CHECKED[key]:
            bad.append(k)
    return bad


def flow_needs(model) -> int:
    """Which outputs the generic flow must evaluate between events (bits: 1 y_p, 2 y_r, 4 u_c).

    During a flow every networked signal is held (``zhat``); a live value is read only where a
    signal is not networked: ``u_c`` entries by the plant's input, ``y_p``/``y_r`` entries by the
    controller (whose output or dynamics then needs them). At events every output is evaluated.
    """
    sp, sr, _, sc = model.slices
    live = ~model.mask
    uc = bool(live[sc].any())
    ctrl = uc or model.n_c > 0
    return (1 if ctrl and live[sp].any() else 0) | (2 if ctrl and live[sr].any() else 0) | (4 if uc else 0)


def _is_linear_loop(p, r, c, ff):
    from ..networks import _static_zero
    from ..systems import LinearMap

    lin = lambda f: isinstance(f, LinearMap)  # noqa: E731
    return (lin(p.dynamics) and lin(p.output) and lin(r.dynamics) and lin(r.output) and lin(c.output)
            and (c.dynamics is None or lin(c.dynamics))
            and (ff.output is _static_zero or (lin(ff.output) and ff.output.M.size == 0)))


def _code(obj) -> int:
    """The kernel code ``type(obj)`` declares itself (``-1``: a user piece; inherited codes do not count)."""
    return type(obj).__dict__.get("code", -1)


def _fresh(self_value):
    """``self_value`` with its arrays copied: a trial call leaves no trace in what a run starts from."""
    if not isinstance(self_value, tuple):
        return self_value
    return type(self_value)(*(v.copy() if isinstance(v, np.ndarray) else v for v in self_value))


def _in_numba(err) -> bool:
    """Whether ``err`` was raised inside numba's own Python code (its compiler: an inliner's
    ``NotImplementedError`` or ``AssertionError``), not by the compiled function as it ran (an error of
    compiled code is raised at the call, where no frame of numba's is)."""
    import numba

    root = os.path.dirname(numba.__file__) + os.sep
    tb, last = err.__traceback__, None
    while tb is not None:
        last, tb = tb, tb.tb_next
    return last is not None and last.tb_frame.f_code.co_filename.startswith(root)


def _why(err) -> str:
    from .pieces import first_line

    return first_line(err) if str(err).strip() else type(err).__name__


def _trial(mod, k, p, args):
    """Compile piece ``k`` by calling it once; NotCompilable with numba's reason, or the answer's fault."""
    from numba.core.errors import NumbaError

    from .pieces import first_line

    fn = getattr(mod, f"u{k}")
    name = getattr(p.fn, "__qualname__", repr(p.fn))
    try:
        out = fn(*args)
    except NumbaError as err:
        raise NotCompilable(f"{p.where}: numba cannot compile {name}: {first_line(err)}") from None
    except Exception as err:  # noqa: BLE001 - a run-time error at the trial point (say 0/0) is the run's business
        if _in_numba(err):                 # numba's compiler failed in a way of its own: cannot compile
            raise NotCompilable(f"{p.where}: numba cannot compile {name}: {_why(err)}") from None
        return
    if p.role in ("w", "phi", "gamma"):
        if isinstance(out, (bool, np.bool_)) or not isinstance(out, (int, float, np.integer, np.floating)):
            raise NotCompilable(f"{p.where}: {name} returns {type(out).__name__}; it must return one number")
    elif p.role == "select":
        node = out[0] if isinstance(out, tuple) and len(out) == 2 else None
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)):
            raise NotCompilable(f"{p.where}: {name} returns {out!r}; select must return (node, state) with an "
                                "integer node")
    elif not (isinstance(out, np.ndarray) and out.shape == args[-1].shape):
        raise NotCompilable(f"{p.where}: {name} returns {out!r}; quantize must return an array of the input's shape")


_PIECES_TRIED = Memo()   # (kernel module, argument types, nodes): its pieces' trial calls passed
_NOT_INLINED = Memo()    # kernel modules whose pieces numba compiled but could not inline into their hooks


# What was tried in a cached kernel module is remembered on the machine as well, in a file beside it: a trial
# compiles each piece by itself (numba cannot cache those: their key would be the user's file alone), about
# 0.5-1 s a piece in every process, each worker of a batch included. The module's name is the hash of its
# text and of the code and globals of every user object it calls (generated._code_digest), so a mark holds
# for as long as the module does; a module of this process only (no file) keeps its marks in memory.
def _marks_file(mod):
    f = getattr(mod, "__file__", None)
    return Path(f).with_suffix(".tried") if f else None


def _mark_key(tried, pieces) -> str:
    kinds = [(type(pc.self_value).__module__, type(pc.self_value).__qualname__, getattr(pc.self_value, "_fields", None))
             for pc in pieces]
    return hashlib.sha256(repr((tried[1:], kinds)).encode()).hexdigest()[:32]


def _marked(mod, key: str) -> bool:
    f = _marks_file(mod)
    try:
        return f is not None and key.encode() in f.read_bytes().split()      # bytes: a damaged file still reads
    except OSError:
        return False


def _mark(mod, key: str) -> None:
    f = _marks_file(mod)
    if f is None:
        return
    try:
        with open(f, "a", encoding="ascii") as fh:       # one short line: one write, appended whole
            fh.write(key + "\n")
    except OSError:
        pass                                             # a cache folder nqcs cannot write: tried again next time


def _hook_trials(mod, pieces, HP, S, n_nodes):
    """Compile the hooks (with the argument types the kernel uses) so that a typing fault names its piece."""
    from numba.core.errors import NumbaError

    from .pieces import first_line

    calls = {"w": lambda p, z: mod.hw(p.index, z, z, z, 0, HP), "phi": lambda p, z: mod.hphi(p.index, z, HP),
             "gamma": lambda p, z: mod.hgam(p.index, z, z, z, z, 0, HP),
             "select": lambda p, z: mod.hsel(p.index, S.copy(), 0, np.zeros(n_nodes[p.index]), HP),
             "quant": lambda p, z: mod.hq(p.index, z, HP)}
    for p in pieces:
        try:
            n = p.n_state if p.role == "quant" else (0 if p.layout is None else len(p.layout.global_index))
            calls[p.role](p, np.zeros(n))
        except NumbaError as err:
            raise NotCompilable(f"{p.where}: numba cannot compile the call of "
                                f"{getattr(p.fn, '__qualname__', p.fn)!r}: {first_line(err)}") from None
        except Exception as err:  # noqa: BLE001 - run-time errors at the trial point are the run's business
            if _in_numba(err):             # e.g. its inliner's NotImplementedError for a *args piece
                raise NotCompilable(f"{p.where}: numba cannot compile the call of "
                                    f"{getattr(p.fn, '__qualname__', p.fn)!r}: {_why(err)}") from None


def prepare(model):
    """Pack ``model`` for the kernel; raise :class:`NotCompilable` naming what cannot be compiled."""
    from .layout import pack_layout
    from .pieces import piece
    from .registry import flow_for
    from ..networks import _static_zero

    sysm = model.system
    N = len(model.nets)
    gidx, g_off, nd_lo, nd_hi, nd_off = [], [0], [], [], [0]
    q_kind, q_n, q_m, mu0, z_om, z_min, z_out = [], [], [], [], [], [], []
    proto, trig, t_g, t_r, t_l, t_w, w_code, phi_code = [], [], [], [], [], [], [], []
    w_bits = np.zeros((N, 6), dtype=np.bool_)       # a built-in W's channels, by _W_BITS
    eta_p, eta_r, eta_off, pair_p, pair_r, pair_off, tau0 = [], [], [0], [], [], [0], []
    w_q, wq_off = [], [0]
    pieces, n_nodes = [], []
    n_y, n_u = model.n_y, model.n_u

    def channel(g):          # the W channel of global signal g: z = (y_p, y_r, u_f, u_c)
        return "p" if g < n_y else ("r" if g < 2 * n_y else ("f" if g < 2 * n_y + n_u else "c"))

    for i, spec in enumerate(model.nets):
        net, lay = spec.network, spec.layout
        where = f"network '{net.name}'"
        n_nodes.append(spec.n_nodes)
        playout = pack_layout(lay)
        pc = _code(net.protocol)
        if pc in (0, 1):
            proto.append(pc)
        else:
            proto.append(2)
            pieces.append(piece("select", i, f"{where}: protocol {type(net.protocol).__name__}", net.protocol,
                                n_nodes=spec.n_nodes))
        tr = net.trigger
        tc = _code(tr)
        t_g.append(0.0), t_r.append(0.0), t_l.append(0.0), t_w.append(math.nan), w_code.append(0), phi_code.append(0)
        if tc == 0:
            trig.append(0)
        elif tc == 1:
            trig.append(1)
            t_g[-1], t_r[-1], t_l[-1] = tr.gamma, tr.rho, tr.lambda_bar
            wc = _code(tr.W)
            if wc in (0, 1):
                w_code[-1] = wc
                for c in tr.W.channels:
                    w_bits[i, _W_BITS[c]] = True
                if wc == 1:
                    w_bits[i, _W_BITS["mu"]] = True          # |mu_i| always enters
                    t_w[-1] = tr.W.omega
            else:
                w_code[-1] = 2
                pieces.append(piece("w", i, f"{where}: trigger W {getattr(tr.W, '__qualname__', type(tr.W).__name__)}",
                                    tr.W, layout=playout))
            if _code(tr.phi) != 0:
                phi_code[-1] = 1
                pieces.append(piece("phi", i, f"{where}: trigger phi "
                                    f"{getattr(tr.phi, '__qualname__', type(tr.phi).__name__)}", tr.phi, layout=playout))
        else:
            trig.append(2)
            pieces.append(piece("gamma", i, f"{where}: trigger {type(tr).__name__}", tr, layout=playout))
        gidx.extend(lay.global_index.tolist())
        g_off.append(len(gidx))
        # a built-in W's selected errors (besides e_eta): their local indices, channel by channel in the order
        # p, r, c, f, each in the network's order (the order of the kernel's sum)
        if trig[-1] == 1 and w_code[-1] in (0, 1):
            for c in ("p", "r", "c", "f"):
                if w_bits[i, _W_BITS[c]]:
                    w_q.extend(q for q, g in enumerate(lay.global_index.tolist()) if channel(g) == c)
        wq_off.append(len(w_q))
        for sl, qz, zm, nd in zip(lay.node_slices, spec.quantizers, spec.zooms, net.nodes):
            from ..quantizers import Zoom

            if type(zm) is not Zoom:
                raise NotCompilable(f"{where}, node '{nd.name}': zoom {type(zm).__name__} is a Zoom subclass; the "
                                    "compiled engine runs Zoom's own rule (eq 8 with its floor and zoom-out)")
            nd_lo.append(sl.start)
            nd_hi.append(sl.stop)
            if qz is None:
                q_kind.append(0), q_n.append(0.0), q_m.append(0.0), mu0.append(0.0)
            elif _code(qz) == 1:
                q_kind.append(1), q_n.append(qz.error_bound), q_m.append(qz.range), mu0.append(zm.mu0)
            else:
                d = sl.stop - sl.start
                m_, n_, _ = qz.constants(d)
                q_kind.append(2), q_n.append(float(n_)), q_m.append(float(m_)), mu0.append(zm.mu0)
                pc_ = piece("quant", len(nd_lo) - 1, f"{where}, node '{nd.name}': quantizer {type(qz).__name__}", qz)
                pc_.n_state = d                                  # the trial input's length
                pieces.append(pc_)
            z_om.append(zm.omega), z_min.append(zm.mu_min)
            z_out.append(math.nan if zm.zoom_out is None else zm.zoom_out)
        nd_off.append(len(nd_lo))
        if trig[-1] == 1 and w_code[-1] in (0, 1) and w_bits[i, _W_BITS["eta"]]:
            eta_p.extend(lay._eta_p.tolist()), eta_r.extend(lay._eta_r.tolist())
        eta_off.append(len(eta_p))
        pair_p.extend(lay.pair_p.tolist()), pair_r.extend(lay.pair_r.tolist())
        pair_off.append(len(pair_p))
        tau0.append(net.tau0)
    # the tables, per network and per node (kernels.fast.TABLES)
    I = np.int64  # noqa: E741
    F = np.float64
    packed = dict(
        gidx=np.array(gidx, I), g_off=np.array(g_off, I), nd_lo=np.array(nd_lo, I), nd_hi=np.array(nd_hi, I),
        nd_off=np.array(nd_off, I), q_kind=np.array(q_kind, I), q_n=np.array(q_n, F), q_m=np.array(q_m, F),
        mu0=np.array(mu0, F), z_omega=np.array(z_om, F), z_min=np.array(z_min, F), z_out=np.array(z_out, F),
        proto=np.array(proto, I), trig=np.array(trig, I), t_gamma=np.array(t_g, F), t_rho=np.array(t_r, F),
        t_lam=np.array(t_l, F), t_omega=np.array(t_w, F), w_code=np.array(w_code, I),
        w_mu=w_bits[:, _W_BITS["mu"]].astype(I),
        phi_code=np.array(phi_code, I), eta_p=np.array(eta_p, I), eta_r=np.array(eta_r, I),
        eta_off=np.array(eta_off, I), pair_p=np.array(pair_p, I), pair_r=np.array(pair_r, I),
        pair_off=np.array(pair_off, I), tau0=np.array(tau0, F), w_q=np.array(w_q, I), wq_off=np.array(wq_off, I))
    p, r, c, ff = sysm.plant, sysm.reference, sysm.controller, sysm.feedforward
    fused = flow_for(model)                  # a registered fused flow map (e.g. the robot arms), by match
    trials = None
    if fused is not None:
        flow = ("fused", fused.rhs, fused.signals)
        P = fused.pack(model)
    elif _is_linear_loop(p, r, c, ff):
        flow = ("linear",)
        ny, nu = model.n_y, model.n_u
        F = lambda M, rows, cols: np.ascontiguousarray(M, float).reshape(rows, cols)  # noqa: E731
        Nf = np.zeros((nu, r.n_states)) if ff.output is _static_zero else F(ff.output.N, nu, r.n_states)
        cd = c.dynamics
        P = (F(p.dynamics.M, p.n_states, p.n_states), F(p.dynamics.N, p.n_states, nu), F(p.output.M, ny, p.n_states),
             F(r.dynamics.M, r.n_states, r.n_states), F(r.dynamics.N, r.n_states, nu), F(r.output.M, ny, r.n_states),
             Nf,
             np.zeros((0, 0)) if cd is None else F(cd.M, c.n_states, c.n_states),
             np.zeros((0, 2 * ny)) if cd is None else F(cd.N, c.n_states, 2 * ny),
             F(c.output.M, nu, c.n_states), F(c.output.N, nu, 2 * ny),
             np.array([model.n_p, model.n_r, model.n_c, ny, nu], dtype=np.int64))
    else:
        ny, nu = model.n_y, model.n_u
        specs = [(p.dynamics, p, "plant", "dynamics", p.n_states, nu, p.n_states),
                 (p.output, p, "plant", "output", p.n_states, nu, ny),
                 (r.dynamics, r, "reference", "dynamics", r.n_states, nu, r.n_states),
                 (r.output, r, "reference", "output", r.n_states, nu, ny),
                 (ff.output, ff, "feedforward", "output", 0, r.n_states, nu),
                 (c.dynamics, c, "controller", "dynamics", c.n_states, 2 * ny, c.n_states),
                 (c.output, c, "controller", "output", c.n_states, 2 * ny, nu)]
        twins = [_twin(*sp) for sp in specs]
        trials = [(jf, pr, sp[4], sp[5], sp[6]) for (jf, pr, _), sp in zip(twins, specs)]
        dims = np.array([model.n_p, model.n_r, model.n_c, ny, nu, flow_needs(model)], dtype=np.int64)
        flow = ("user", [p.dynamics, p.output, r.dynamics, r.output, ff.output, c.dynamics, c.output],
                [fn for fn, _, _ in twins], [into for _, _, into in twins])
        P = tuple(pr for _, pr, _ in twins) + (dims,)
    if flow[0] == "user" or (pieces and flow[0] == "linear"):
        # the shared kernel (nqcs.kernels.indirect): the flow and the pieces' hooks through function pointers,
        # compiled once per machine. nqcs's own flows with nqcs's own pieces keep their inlined kernels, and so
        # does a registered fused flow with user pieces: through a pointer the robot arms' flow ran 1.7x slower
        # (benchmarks/ratios.py, user_w_s: 2.1x fast_s against 1.3x inlined)
        from ..kernels.generated import blob_pieces, indirect_params

        ip, bh = indirect_params(flow[0], P), blob_pieces(pieces)
        if ip is not None and bh is not None:
            flow, P = ("indirect", flow, ip[1], bh[1]), ip[0]
    if flow[0] == "indirect":
        HP = bh[0]
    else:
        HP = tuple((pc.layout if pc.layout is not None else 0, pc.self_value if pc.self_value is not None else 0)
                   for pc in pieces)
    S = np.zeros((N, max([1] + [pc.n_state for pc in pieces if pc.role == "select"])))
    for pc in pieces:
        if pc.role == "select" and pc.state0 is not None:
            S[pc.index, :pc.n_state] = pc.state0
    if flow[0] == "indirect":
        # the shared kernel, when this machine has not compiled it yet, compiles in a helper process while this
        # one compiles the model's own functions (kernels.indirect.prewarm)
        from ..kernels.driver import kernel_argtypes
        from ..kernels.indirect import prewarm

        prewarm(kernel_argtypes(model, packed, P, HP, S), "kernel" if pieces else "kernel_lean")
    from ..kernels.generated import build_kernel

    sizes = [tr[2:] for tr in trials] if trials else []
    try:
        mod, cache_note = build_kernel(flow, pieces, sizes, model.n_x)
    except Exception:  # noqa: BLE001 - the in-place forms could not even be defined: the returning forms
        if not sizes:
            raise
        sizes = []
        mod, cache_note = build_kernel(flow, pieces, sizes, model.n_x)
    bad = check_inplace(mod, trials) if trials else ()
    if bad:                                  # a rewritten function that disagrees with its returning form
        sizes = [None if k in bad else sz for k, sz in enumerate(sizes)]
        mod, cache_note = build_kernel(flow, pieces, sizes, model.n_x)
    if pieces and (mod.__name__ in _NOT_INLINED or _marked(mod, "not-inlined")):
        # its pieces could not be inlined (below): the module that calls them
        mod, cache_note = build_kernel(flow, pieces, sizes, model.n_x, inline=False)
    from ..kernels.indirect import _fingerprint

    tried = (mod.__name__, _fingerprint((HP, S)), tuple(n_nodes)) if pieces else None
    if pieces and tried not in _PIECES_TRIED and _marked(mod, _mark_key(tried, pieces)):
        _PIECES_TRIED.add(tried)         # tried in an earlier process on this machine
    if pieces and tried not in _PIECES_TRIED:
        mu_all = np.array(mu0, float)
        for k, pc in enumerate(pieces):
            if pc.role == "quant":
                args = (_fresh(pc.self_value), np.zeros(pc.n_state))
            elif pc.role == "select":
                st = {"none": None, "int": 0, "float": 0.0}.get(pc.state)
                args = (_fresh(pc.self_value), pc.state0.copy() if pc.state == "array" else st, 0,
                        np.zeros(n_nodes[pc.index]))
            else:
                ng = len(pc.layout.global_index)
                lo, hi = nd_off[pc.index], nd_off[pc.index + 1]
                z0, mu_i = np.zeros(ng), mu_all[lo:hi].copy()
                core = {"w": (z0, mu_i, z0, 0, 0, pc.layout), "phi": (z0, pc.layout),
                        "gamma": (z0, z0, mu_i, z0, 0, pc.layout)}[pc.role]
                args = core if pc.self_value is None else (_fresh(pc.self_value),) + core
            _trial(mod, k, pc, args)
        # on copies: a trial call must leave no trace in what the run starts from (a piece that writes into
        # its own fields would otherwise start the run one call ahead)
        def hooks(m):
            _hook_trials(m, pieces, tuple(a.copy() for a in HP) if flow[0] == "indirect" else
                         tuple((lay, _fresh(sv)) for lay, sv in HP), S, n_nodes)

        try:
            hooks(mod)
        except NotCompilable:
            # each piece compiled by itself (above), but not inlined into its hook: numba's inliner has limits
            # of its own; the module again, with the pieces called
            _NOT_INLINED.add(mod.__name__)
            _mark(mod, "not-inlined")
            mod, cache_note = build_kernel(flow, pieces, sizes, model.n_x, inline=False)
            hooks(mod)
            tried = (mod.__name__,) + tried[1:]
        _PIECES_TRIED.add(tried)         # tried once per module and argument types in this process
        _mark(mod, _mark_key(tried, pieces))
    if flow[0] == "indirect":
        from ..kernels.indirect import IndirectKernel

        lean = "" if pieces else "_lean"           # no user pieces: their branches pruned (fast.USER_TOKENS)
        kern, kern45 = IndirectKernel.of(mod, "kernel" + lean), IndirectKernel.of(mod, "kernel_rk45" + lean)
    else:
        kern, kern45 = mod.kernel, mod.kernel_rk45
    packed.update(kernel=kern, kernel_rk45=kern45, kernel_cache=cache_note, HP=HP, S=S,
                  pieces=tuple(pc.where for pc in pieces), kernel_shared=flow[0] == "indirect")
    return None, None, P, packed
