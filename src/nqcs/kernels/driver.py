"""The Python side of the compiled engine: allocate, call the kernel (in a thread when long, for
Ctrl-C and progress), check its status and hand the arrays back to the front door.
"""
from __future__ import annotations

import numpy as np

from .fast import _INFO_COUNTS, _K_GAMMA, _K_NODE, _K_ORDER, _K_QUANT, _K_SIGNAL, _Q_NAN, EVENTS, ROWS, TABLES

__all__ = ["run"]


def run(model, t_final, x0, zhat0, schedules, *, method="rk4", max_step=1e-3, rtol=1e-6, atol=1e-9, max_norm=1e8,
        store_every=1, prepared=None, progress=None):
    """Simulate ``model`` with the compiled kernel; returns the raw arrays of a result (see ``simulate``).

    ``schedules``: per network ``(sampling instants, arrival instants)``
    (:func:`nqcs.timing.arrival_times`).
    """
    if prepared is None:
        from ..compile.pack import prepare

        prepared = prepare(model)
    rhs, sig, P, pk = prepared
    N = len(model.nets)
    times = np.concatenate([np.asarray(s[0], float) for s in schedules]) if N else np.zeros(0)
    arrivals = np.concatenate([np.asarray(s[1], float) for s in schedules]) if N else np.zeros(0)
    s_off = np.zeros(N + 1, np.int64)
    s_off[1:] = np.cumsum([len(s[0]) for s in schedules])
    n_ev_max = 2 * int(s_off[-1])
    full = 2 * n_ev_max + 3
    cap = full if store_every == 1 else (2 if store_every == 0 else full // store_every + 3)
    R, E, underflow, info = _buffers(model, cap, n_ev_max)
    x = np.array(x0, dtype=float)
    zhat = np.array(zhat0, dtype=float)
    mu = pk["mu0"].copy()
    # a short run (under ~0.1 s) is called directly: a thread costs about a millisecond, Ctrl-C waits at most that
    if int(s_off[-1]) > _THREAD_SAMPLES or progress is not None and int(s_off[-1]) > _THREAD_SAMPLES // 10:
        def call(fn, inf, *a):
            return _interruptible(fn, inf, *a, progress=progress)
    else:
        def call(fn, _info, *a):
            return fn(*a)
    try:
        opts = (float(t_final), float(max_step), float(max_norm), int(store_every), _METHODS[method], float(rtol),
                float(atol))
        n_rows, n_ev, status = call(_call_kernel, info, pk, P, model, x, zhat, opts, mu, times, arrivals, s_off, R, E,
                                    underflow, info)
    except ValueError as err:
        msg = str(err)
        if not msg.startswith("nqcs-shape: "):
            raise
        raise ValueError(_shape_message(model, msg[len("nqcs-shape: "):])) from None
    if status == _K_ORDER:  # pragma: no cover - excluded by timing.arrival_times (Assumption 2)
        from ..errors import NQCSError

        raise NQCSError("an event preceded the current time: an arrival came after the next sampling instant")
    if status == _K_NODE:
        from ..protocols import invalid_node_message

        net = model.nets[int(info[2])].network
        raise ValueError(invalid_node_message(net.protocol, int(info[9]), len(net.nodes)))
    if status == _K_QUANT:
        from ..quantizers import quantizer_fault

        code, node = int(info[9]) % 4, int(info[9]) // 4
        spec = model.nets[int(info[2])]
        what = ("returned NaN for a finite input" if code == _Q_NAN else
                "returned an array of another length than its input during the run")
        raise ValueError(f"network '{spec.network.name}', node '{spec.network.nodes[node].name}', "
                         f"t = {float(info[0]):.6g}: " + quantizer_fault(spec.quantizers[node], what))
    if status in (_K_SIGNAL, _K_GAMMA):
        from ..compile.evaluate import nonfinite_message

        net = model.nets[int(info[2])].network
        raise ValueError(nonfinite_message(net, float(info[0]), status == _K_GAMMA))
    rows = {k: v[:n_rows] for k, v in R.items()}
    events = {k: v[:n_ev] for k, v in E.items()}
    return {"arrays": rows, "event_arrays": events, "status": int(status), "x_final": x,
            "counts": info[_INFO_COUNTS:].reshape(N, 3).astype(np.int64),
            "t_end": float(info[0]), "j_end": int(info[1]), "max_eta": float(info[3]), "mu_underflow": [None if u != u else u for u in underflow.tolist()]}


def _buffers(model, cap, n_ev_max):
    """The stored rows (``cap`` of them), the event log, the underflow times and ``info`` of a run."""
    N, nx, nz, nmu = len(model.nets), model.n_x, model.n_z, model.n_mu
    R = dict(t=np.empty(cap), j=np.empty(cap, np.int64), x=np.empty((cap, nx)), zhat=np.empty((cap, nz)),
             e=np.empty((cap, nz)), z=np.empty((cap, nz)), mu=np.empty((cap, nmu)), tau=np.empty((cap, N)),
             kappa=np.empty((cap, N), np.int64), b=np.empty((cap, N), np.int64), m=np.empty((cap, nz)))
    E = dict(t=np.empty(n_ev_max), j=np.empty(n_ev_max, np.int64), network=np.empty(n_ev_max, np.int64),
             kind=np.empty(n_ev_max, np.int64), node=np.empty(n_ev_max, np.int64),
             transmitted=np.empty(n_ev_max, np.bool_), gamma=np.empty(n_ev_max), saturated=np.empty(n_ev_max, np.bool_))
    underflow = np.full(N, np.nan)
    info = np.zeros(_INFO_COUNTS + 3 * N)        # its entries: nqcs.kernels.fast._INFO_COUNTS
    info[4], info[5], info[6] = 2 * model.n_y + 3 * model.n_u, model.n_y, model.n_u
    return R, E, underflow, info


def _kernel_args(pk, P, model, x, zhat, opts, mu, times, arrivals, s_off, R, E, underflow, info, HP=None):
    """The kernel's arguments after the seven functions, as :func:`_call_kernel` passes them."""
    return (P, pk["HP"] if HP is None else HP, pk["S"].copy(), model.n_p, model.n_r, model.mask, x, zhat, mu, opts,
            tuple(pk[k] for k in TABLES), (times, arrivals, s_off), tuple(R[k] for k in ROWS),
            tuple(E[k] for k in EVENTS), underflow, info)


def kernel_argtypes(model, tables, P, HP, S):
    """numba's types of the shared kernel's arguments for ``model`` (the seven function types first), from
    placeholder buffers of the kinds a run passes: for compiling the kernel ahead of the run
    (:func:`nqcs.kernels.indirect.prewarm`). ``tests/test_indirect.py`` checks them against a real call's."""
    import numba

    from .indirect import _TYPES

    R, E, underflow, info = _buffers(model, 1, 1)
    pk = dict(tables, HP=HP, S=S)
    HP = (HP[0].copy(), HP[1])                      # as _call_kernel passes the shared kernel's (HB, HI)
    z = np.zeros(1)
    opts = (1.0, 1.0, 1.0, 1, 0, 1.0, 1.0)            # (t_final, max_step, max_norm, store_every, method, rtol, atol)
    args = _kernel_args(pk, P, model, np.zeros(model.n_x), np.zeros(model.n_z), opts, pk["mu0"].copy(), z, z,
                        np.zeros(2, np.int64), R, E, underflow, info, HP=HP)
    return _TYPES + tuple(numba.typeof(a) for a in args)


#: The kernel's integration methods.
_METHODS = {"rk4": 0, "rk45": 1}


def kernel_of(pk, method):
    """The prepared model's kernel for an integration method (a name of :data:`_METHODS` or its code): each
    kernel module has one per method, compiled at its first run (an RK4 kernel never compiles RK45)."""
    return pk["kernel"] if _METHODS.get(method, method) == 0 else pk["kernel_rk45"]

#: Runs with more sampling instants than this go to a worker thread (see :func:`_interruptible`).
_THREAD_SAMPLES = 20_000


def _interruptible(fn, info, *args, progress=None):
    """Run the kernel (which releases the GIL) in a worker thread so that Ctrl-C reaches Python at once.

    On ``KeyboardInterrupt`` the kernel is told to stop (``info[7] = 1``; it checks every 4096 events),
    joined, and the interrupt raised again: a compiled run honours Ctrl-C within about a second.
    ``progress(t)`` is called about every 0.2 s with the time the kernel has reached (``info[8]``).
    """
    import threading

    box = {}

    def target():
        try:
            box["out"] = fn(*args)
        except BaseException as err:  # noqa: BLE001 - handed to the caller's thread
            box["err"] = err

    th = threading.Thread(target=target, name="nqcs-kernel", daemon=True)
    th.start()
    try:
        last = 0.0
        while th.is_alive():
            th.join(0.05)
            if progress is not None and info[8] > last:
                import time as _time

                now = _time.monotonic()
                if now - box.get("shown", 0.0) >= 0.2:
                    last = float(info[8])
                    box["shown"] = now
                    progress(last)
    except KeyboardInterrupt:
        info[7] = 1.0
        th.join()
        raise
    if "err" in box:
        raise box["err"]
    return box["out"]


def _shape_message(model, which):
    """The error for a user function whose output length changed during a compiled run."""
    role, what = which.split()
    sysm = model.system
    obj = getattr(sysm, role)
    n = {"plant": {"output": sysm.n_y, "dynamics": model.n_p}, "reference": {"output": sysm.n_y,
                                                                            "dynamics": model.n_r},
         "feedforward": {"output": sysm.n_u}, "controller": {"output": sysm.n_u, "dynamics": model.n_c}}[role][what]
    return (f"{role} '{obj.name}': {what}(t, x, u, params) returned an array of another length than ({n},) during "
            "the run (it had the right length at t = 0); the compiled engine stops rather than read past it")


def _call_kernel(pk, P, model, x, zhat, opts, mu, times, arrivals, s_off, R, E, underflow, info):
    # every run starts from the pieces' fields as prepared (a piece may write into its own array fields)
    HP = pk["HP"]
    if pk.get("kernel_shared"):
        HP = (HP[0].copy(), HP[1])       # the shared kernel's (HB, HI)
    elif any(isinstance(v, np.ndarray) for _, sv in HP if isinstance(sv, tuple) for v in sv):
        from ..compile.pack import _fresh

        HP = tuple((lay, _fresh(sv)) for lay, sv in HP)
    return kernel_of(pk, opts[4])(*_kernel_args(pk, P, model, x, zhat, opts, mu, times, arrivals, s_off, R, E,
                                                underflow, info, HP=HP))
