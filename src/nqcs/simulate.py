"""The front door: ``simulate(system, t_final, ...) -> SimulationResult``."""
from __future__ import annotations

import functools
import math
import os
from importlib.metadata import PackageNotFoundError, version

import numpy as np

from .compile import compile_model
from .diagnostics import diagnose
from .errors import STATUS_SUCCESS, check_positive
from .networks import NetworkedSystem
from .results import SimulationResult, log_counts
from .timing import schedule

__all__ = ["simulate", "simulate_prepared", "memory_estimate", "check_options", "check_seed", "METHODS", "ENGINES",
           "FallbackWarning"]

METHODS = ("rk4", "rk45", "dop853")
ENGINES = ("auto", "fast", "reference")


class FallbackWarning(UserWarning):
    """The compiled engine could not run a model; the reference engine ran it instead (the message says why)."""


_STORE_MAX = 2 ** 62         # every k-th point for larger k is "the first and the last": the same run


def _store_every(store):
    if isinstance(store, str) and store == "full":
        return 1
    if isinstance(store, str) and store == "events":
        return 0
    if isinstance(store, (int, np.integer)) and not isinstance(store, bool) and store >= 1:
        return int(min(store, _STORE_MAX))
    raise ValueError(f"store={store!r}: use 'full', 'events' (event log and end points only) or an integer k >= 1 "
                     "(every k-th point)")


def check_seed(seed, name: str = "seed"):
    """``None``, a ``SeedSequence`` or a whole number >= 0 (what ``numpy.random.SeedSequence`` takes)."""
    if seed is None or isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"{name}={seed!r} must be a whole number >= 0, a SeedSequence or None")
    if seed < 0:
        raise ValueError(f"{name}={seed!r} must be >= 0 (numpy's SeedSequence takes non-negative integers)")
    return int(seed)


def duplicate_seeds(seeds, run_keys=None) -> str | None:
    """The one rule for repeated seeds, shared by scenario files and :func:`nqcs.simulate_batch`.

    A seed given twice to runs that are otherwise the same is the same run twice: refused (the message
    says which). ``run_keys``: one hashable key per run for everything else that run gets (parameters,
    initial states); ``None``: the runs differ by their seed only, as a scenario file's do (each seed
    there is one run and one results file). A batch may repeat a seed over different parameters.
    """
    keys = [None] * len(seeds) if run_keys is None else list(run_keys)
    seen, dup = set(), set()
    for sd, key in zip(seeds, keys):
        if isinstance(sd, np.random.SeedSequence) or sd is None:
            continue
        k = (int(sd), key)
        if k in seen:
            dup.add(int(sd))
        seen.add(k)
    if not dup:
        return None
    return (f"seed(s) {sorted(dup)} given more than once to runs that differ in nothing else: the same run twice "
            "(each seed is one run" + (" and one results file)" if run_keys is None else ")"))


def check_options(*, t_final, max_step=1e-3, max_norm=1e8, store="full", engine="auto", method="rk4",
                  rtol=1e-10, atol=1e-12, seeds=(), run_keys=None) -> list[tuple[str, str]]:
    """Every problem with a run's options, as ``(option, message)`` pairs; empty when all are fine.

    The one definition shared by :func:`simulate`, :func:`nqcs.simulate_batch` and scenario
    files (``nqcs validate`` accepts exactly what ``nqcs run`` can run); repeated seeds by
    :func:`duplicate_seeds` (``run_keys`` as there).
    """
    out = []

    def check(name, fn, *args, **kw):
        try:
            fn(*args, **kw)
        except (TypeError, ValueError) as err:
            out.append((name, str(err).replace("simulate: ", "")))

    check("t_final", check_positive, "simulate", "t_final", t_final)
    if max_step is not None:         # None: the method's default (default_max_step)
        check("max_step", check_positive, "simulate", "max_step", max_step, allow_inf=method != "rk4")
    check("max_norm", check_positive, "simulate", "max_norm", max_norm, allow_inf=True)
    check("rtol", check_positive, "simulate", "rtol", rtol)
    check("atol", check_positive, "simulate", "atol", atol)
    check("store", _store_every, store)
    if engine not in ENGINES:
        out.append(("engine", f"unknown engine {engine!r}; valid: {list(ENGINES)}"))
    if method not in METHODS:
        out.append(("method", f"unknown method {method!r}; valid: {list(METHODS)}"))
    n_bad = len(out)
    for k, sd in enumerate(seeds):
        check(f"seeds[{k}]", check_seed, sd, f"seeds[{k}]")
    if len(out) == n_bad:                       # every seed valid: now whether one repeats a run
        dup = duplicate_seeds(list(seeds), run_keys)
        if dup:
            out.append(("seeds", dup))
    return out


def default_max_step(method) -> float:
    """``max_step`` when none is given: ``1e-3`` for RK4's equal steps, unbounded for the adaptive methods."""
    return 1e-3 if method == "rk4" else math.inf


def _raise_options(problems):
    if problems:
        raise ValueError("simulate: " + "; ".join(msg for _, msg in problems))


def _vector(name, value, n):
    if value is None:
        if n == 0:
            return np.zeros(0)
        raise ValueError(f"{name} is required (length {n})")
    a = np.asarray(value, dtype=float).ravel()
    if a.size != n:
        raise ValueError(f"{name} has length {a.size}, expected {n}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}]={float(a[bad[0]])!r} must be finite")
    return a


@functools.lru_cache(maxsize=1)
def _package_version():
    try:
        return version("nqcs")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


def simulate(system: NetworkedSystem, t_final: float, *, xp0, xr0, xc0=None, zhat0="exact", seed=None,
             method: str = "rk4", max_step: float | None = None, rtol: float = 1e-10, atol: float = 1e-12,
             max_norm: float = 1e8, progress=None, engine: str = "auto", store="full") -> SimulationResult:
    """Simulate the hybrid model (13) of ``system`` on ``[0, t_final]``.

    Parameters
    ----------
    system : NetworkedSystem
    t_final : float
        Horizon; events at ``t <= t_final`` are processed.
    xp0, xr0, xc0 : array_like
        Initial plant, reference and controller states (``xc0`` may be
        omitted for a static controller).
    zhat0 : "exact", "zero" or array_like
        Initial held values of the networked signals: ``"exact"`` (default)
        starts with no network-induced error, ``e(0, 0) = 0``; ``"zero"``
        holds zeros; an array of length ``n_z`` gives them explicitly.
    seed : int, SeedSequence or None
        Seeds the random timing laws; one child ``SeedSequence`` per network
        (``SeedSequence.spawn``). ``None`` draws fresh entropy, which is
        recorded in ``result.meta["seed_entropy"]`` so the run can be redone.
        A ``SeedSequence`` is spawned from at every run (numpy's rule: its
        next run gets other children); the run is redone with
        ``SeedSequence(int(meta["seed_entropy"]), spawn_key=meta["seed_spawn_key"],
        n_children_spawned=meta["seed_children_offset"])``.
    method : {"rk4", "rk45", "dop853"}
        Flow integrator, every flow ending exactly at the next event time:
        ``"rk4"`` fixed-step classic Runge-Kutta, each flow split into equal
        steps of at most ``max_step``; ``"rk45"`` Dormand-Prince 5(4) with
        error control (``rtol``/``atol``, steps of at most ``max_step``, the
        step size carried across events), in both engines; ``"dop853"``
        SciPy's DOP853 restarted at every event (reference engine only).
    max_step : float, optional
        Default ``1e-3`` for ``"rk4"``, unbounded for the adaptive methods.
    rtol, atol : float
        Tolerances of ``"rk45"`` and ``"dop853"`` (the error of a step is
        measured against ``atol + rtol * |x|``, componentwise, RMS norm).
    max_norm : float
        The run stops with ``status == "diverged"`` when a state component
        is not finite or its magnitude exceeds this bound.
    progress : callable, optional
        Called as ``progress(t)`` about every 1% of the horizon (the reference
        engine) or about every 0.2 s of wall time (the compiled engine, for runs
        of more than 2,000 samples), and once at the end.
    engine : {"auto", "fast", "reference"}
        ``"fast"``: the compiled (numba) engine; ``"reference"``: the readable
        NumPy engine; ``"auto"`` (default): the compiled one whenever the model
        and ``method`` allow. A model the compiled engine cannot run (a user
        protocol, a callable numba cannot compile, ...) runs in the reference
        engine with a :class:`FallbackWarning` that says why. Both engines give
        the same events and decisions and states equal to rounding.
    store : "full", "events" or int
        Which points of the hybrid time domain are kept: all (default), only
        the first and the last (``"events"``: the event log is always kept), or
        every ``k``-th (and the last). Memory is proportional to what is kept.

    Returns
    -------
    SimulationResult
    """
    if not isinstance(system, NetworkedSystem):
        raise TypeError(f"system must be a NetworkedSystem, got {type(system).__name__}")
    _raise_options(check_options(t_final=t_final, max_step=max_step, max_norm=max_norm, store=store, engine=engine,
                                 method=method, rtol=rtol, atol=atol))
    seed = check_seed(seed)
    max_step = default_max_step(method) if max_step is None else max_step
    t_final, max_step, max_norm = float(t_final), float(max_step), float(max_norm)
    rtol, atol = float(rtol), float(atol)
    store_every = _store_every(store)
    model, memo, kept = _reused(system)
    raw, used, ss = _run(model, memo, t_final, xp0=xp0, xr0=xr0, xc0=xc0, zhat0=zhat0, seed=seed, method=method,
                         max_step=max_step, rtol=rtol, atol=atol, max_norm=max_norm, progress=progress,
                         engine=engine, store_every=store_every)
    if kept is not None and kept is not memo:     # what this call prepared, for the next (one atomic update)
        new = {k: v for k, v in memo.items() if k[0] == "engine" or (k not in kept and (
            k[0] == "schedule" or (k[0] == "memory" and v == "small")))}
        if sum(k[0] != "engine" for k in kept.copy()) + len(new) > 64:
            new = {k: v for k, v in new.items() if k[0] == "engine"}     # many horizons: their schedules not kept
        kept.update(new)
    return _build_result(model, raw, dict(
        t_final=t_final, method=method, max_step=max_step, rtol=rtol, atol=atol, max_norm=max_norm,
        seed_entropy=str(ss[0]), seed_spawn_key=list(ss[1]), seed_children_offset=ss[2], engine=used, store=store,
        nqcs_version=_package_version()))


def _reused(system):
    """``(model, memo, kept)`` for ``system``: its compiled model and prepared engines as the last call left them
    when nothing they were made from has changed since (:func:`_fingerprint`), else made anew.

    A second ``simulate`` of the same system then skips the model's checks, the packing of its tables and the
    kernel's lookup (about 0.4 ms a call, as much as a tenth of a run of the paper's case). Kept across calls:
    the prepared engines, the schedules of constant timing (they draw no random numbers) and the memory checks
    of runs too small to check; not kept: the other memory checks (the memory available changes) and the
    schedules of recorded traces (their arrays can be edited in place).
    """
    fp = _fingerprint(system)
    # kept on the system itself (the model refers to its system: a weak-keyed table would keep both alive),
    # never copied or pickled with it (NetworkedSystem.__getstate__)
    got = system.__dict__.get("_nqcs_reused") if fp is not None else None
    if got is not None and got[0] == fp:
        # a copy (atomic under the GIL), so that runs in several threads never share a dict
        return got[1], {k: v for k, v in got[2].copy().items()
                        if k[0] == "engine" or (k[0] == "schedule" and got[3][k[1]])
                        or (k[0] == "memory" and v == "small" and got[4])}, got[2]
    model = compile_model(system)
    memo: dict = {}
    if fp is not None:
        from .timing import Constant, Trace

        const = tuple(type(net.timing) is Constant for net in system.networks)
        # a recorded trace's intervals can be edited in place, and its memory estimate with them: not kept
        no_trace = not any(isinstance(net.timing, Trace) for net in system.networks)
        system.__dict__["_nqcs_reused"] = (fp, model, memo, const, no_trace)
        return model, memo, memo
    return model, memo, None


def _fingerprint(system):
    """What the compiled model and the prepared engines of ``system`` are made of that can change in place:
    the parameters (by value, floats by their bits), the matrices of linear maps, the code and the plain
    globals of the Python functions (:func:`nqcs.kernels.generated._code_digest`). ``None`` (nothing kept)
    where a parameter is not a number or a numeric array, or a network has a piece that is not one of nqcs's
    frozen classes or a plain function (a user object whose fields may change)."""
    if not _FP:
        import types

        from .compile.model import params_key
        from .kernels.generated import _code_digest
        from .protocols import RoundRobin, TryOnceDiscard
        from .quantizers import UniformQuantizer, Zoom
        from .systems import LinearMap
        from .triggers import NormW, PaperETM, TimeTriggered, TrackingErrorPhi, WeightedW

        got = (params_key, _code_digest, (RoundRobin, TryOnceDiscard), UniformQuantizer, Zoom, LinearMap,
               (NormW, WeightedW, TrackingErrorPhi), PaperETM, TimeTriggered, types.FunctionType)
        # one slice assignment, never extend: threads calling simulate for the first time at once each set the
        # same ten entries (two extends made twenty, and every later call of the process failed)
        _FP[:] = got
    (params_key, _code_digest, protocols, UniformQuantizer, Zoom, LinearMap, pieces, PaperETM, TimeTriggered,
     FunctionType) = _FP
    parts, fns, done = [], [], {}
    for s_ in (system.plant, system.reference, system.controller, system.feedforward):
        key = done.get(id(s_.params))          # one dict shared by several systems (the arms) is read once
        if key is None:
            key = done[id(s_.params)] = params_key(s_.params)
        if key is None:
            return None
        parts.append(key)
        for f in (s_.dynamics, s_.output):
            if isinstance(f, LinearMap):
                parts.append((f.M.dtype.str, f.M.shape, f.M.tobytes(), f.N.dtype.str, f.N.shape, f.N.tobytes()))
            elif f is not None:
                fns.append(f)
    for net in system.networks:
        if type(net.protocol) not in protocols:
            return None
        tr = net.trigger
        if type(tr) is PaperETM:
            for pc in (tr.W, tr.phi):
                if type(pc) in pieces:
                    continue
                if not isinstance(getattr(pc, "py_func", pc), FunctionType):
                    return None
                fns.append(pc)
        elif type(tr) is not TimeTriggered:
            return None
        for nd in net.nodes:
            if (nd.quantizer is not None and type(nd.quantizer) is not UniformQuantizer) or type(nd.zoom) is not Zoom:
                return None
    codes, users = [], []
    for f in fns:
        py = getattr(f, "py_func", f)
        if not isinstance(py, FunctionType):
            return None                   # a callable object: its fields may change
        codes.append(py.__code__)
        if not (py.__module__ or "").startswith("nqcs."):
            if py.__closure__ or py.__kwdefaults__:
                return None               # a closure's cells (or keyword defaults) may change: prepared anew
            users.append(f)
    return tuple(parts), tuple(fns), tuple(codes), _code_digest(users) if users else ""


_FP: list = []          # the classes and helpers _fingerprint uses, imported at its first call


def simulate_prepared(system, model, memo, t_final, *, xp0, xr0, xc0=None, seed=None, max_step=1e-3,
                      max_norm=1e8, engine="auto", method="rk4", rtol=1e-10, atol=1e-12):
    """One run of an already compiled ``model`` keeping only the end points (used by :mod:`nqcs.batch`).

    ``memo`` (a dict owned by the caller) keeps what does not change between runs of
    the same model: the compiled engine's packing and the schedules of timing laws
    that draw no random numbers. ``max_step=None``: the method's default. Returns
    ``(raw arrays, engine used)``.
    """
    max_step = default_max_step(method) if max_step is None else float(max_step)
    raw, used, _ = _run(model, memo, float(t_final), xp0=xp0, xr0=xr0, xc0=xc0, zhat0="exact", seed=seed,
                        method=method, max_step=max_step, rtol=float(rtol), atol=float(atol), max_norm=max_norm,
                        progress=None, engine=engine, store_every=0)
    return raw, used


def _available_memory() -> float:
    """Bytes of memory available to this process now (Linux ``MemAvailable``; else the physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024.0
    except OSError:  # pragma: no cover - not Linux
        pass
    try:  # pragma: no cover - not Linux
        import os

        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        return float("inf")


#: Bytes per sampling instant besides the stored points: the schedule (instants, delays, arrivals) and the two
#: events (sampling, arrival) of the log. Measured as the peak resident memory of runs with 8,000 to 200,000
#: instants (docs/engine.md, "Memory"): about 135 B in the compiled engine (compact arrays), about 490 B in the
#: reference engine (each event a Python tuple, then the arrays made from them); the constants add a margin.
_BYTES_PER_SAMPLE = {"fast": 160, "reference": 560}


def _point_bytes(model, engine: str) -> int:
    """Bytes per stored point of the hybrid time domain, at the peak of a run (measured, with a margin).

    The compiled engine writes compact rows of ``8 (2 + n_x + 4 n_z + n_mu + 3 N)`` bytes; the result
    then copies the states (``x_p, x_r, x_c``) and its diagnostics take temporaries of that size
    (measured: ``row + 16 n_x + 16``; ``row + 24 n_x + 32`` is used). The reference engine keeps each
    point as a tuple of small arrays (about 1.3 kB of Python objects besides the numbers) until they
    are stacked into the same rows (measured: 1.9 kB for 4 states, 2.2 kB for 24; ``1300 + 2 row +
    16 n_x`` is used).
    """
    row = 8 * (2 + model.n_x + 4 * model.n_z + model.n_mu + 3 * len(model.nets))
    if engine == "reference":
        return 1300 + 2 * row + 16 * model.n_x
    return row + 24 * model.n_x + 32


def memory_estimate(model, t_final: float, store_every: int, engine: str = "fast") -> dict:
    """The memory a run will need, estimated before it starts (bytes; see :func:`simulate`'s ``store``).

    Counts at most ``max_samples`` sampling instants per network (a bound from the timing law), two events
    each (:data:`_BYTES_PER_SAMPLE`), and the stored points (:func:`_point_bytes`): at most four per sampling
    instant with ``store="full"`` (a flow and a jump point per event), every ``k``-th with ``store=k``, two
    with ``"events"``. ``engine``: ``"fast"`` or ``"reference"``, whose Python objects take about four
    times the memory per event and five to six times per stored point.
    """
    engine = "reference" if engine == "reference" else "fast"
    n = sum(spec.network.timing.max_samples(spec.network.bounds, t_final, spec.network.tau0) for spec in model.nets)
    point = _point_bytes(model, engine)
    rows = 2.0 if store_every == 0 else (4.0 * n + 3) / store_every + 3
    per_sample = _BYTES_PER_SAMPLE[engine]
    return {"samples": n, "rows": rows, "row_bytes": point, "bytes": n * per_sample + rows * point,
            "bytes_events_only": n * per_sample + 2 * point}


#: A run estimated below this many bytes is not checked against the available memory.
_SMALL_RUN = 64 * 2.0 ** 20


def _check_memory(model, t_final, store_every, engine):
    """Raise :class:`TooLargeError` for a run this machine cannot hold now; ``"small"`` for a run below
    :data:`_SMALL_RUN` (which needs no check at a later call either: its estimate depends on the model
    and the options alone), else ``"checked"`` (checked against the memory available now)."""
    est = memory_estimate(model, t_final, store_every, engine)
    if est["bytes"] <= _SMALL_RUN:       # no machine nqcs runs on lacks this: skip reading /proc/meminfo
        return "small"
    avail = _available_memory()
    if est["bytes"] <= 0.8 * avail:
        return "checked"
    from .errors import TooLargeError

    gib = 2.0 ** 30
    hint = (f"store='events' keeps only the event log and the end points and needs about "
            f"{est['bytes_events_only'] / gib:.3g} GiB" if store_every != 0 and est["bytes_events_only"] <= 0.8 * avail
            else "a shorter horizon or a larger smallest interval (eps or T)")
    nets = ", ".join(f"'{s.network.name}' T={s.network.T:g}" for s in model.nets)
    raise TooLargeError(f"simulate: this run needs about {est['bytes'] / gib:.3g} GiB ({est['samples']:.4g} sampling "
                        f"instants over t_final={t_final:g} on networks {nets}; {est['rows']:.4g} stored points of "
                        f"{est['row_bytes']} bytes), more than the {0.8 * avail / gib:.3g} GiB this machine can give "
                        f"it now; use {hint}")


def _run(model, memo, t_final, *, xp0, xr0, xc0, zhat0, seed, method, max_step, rtol, atol, max_norm, progress,
         engine, store_every):
    from .compile import evaluate
    from .kernels import reference
    from .timing import Constant, Trace, arrival_times

    if ("memory", t_final, store_every, engine) not in memo:
        memo[("memory", t_final, store_every, engine)] = _check_memory(
            model, t_final, store_every, "reference" if engine == "reference" else "fast")

    xp0 = _vector("xp0", xp0, model.n_p)
    xr0 = _vector("xr0", xr0, model.n_r)
    xc0 = _vector("xc0", xc0, model.n_c)
    x0 = np.concatenate((xp0, xr0, xc0))
    if isinstance(zhat0, str):
        if zhat0 == "exact":
            zhat_init = None        # made where the reference engine runs (the compiled one makes its own)
        elif zhat0 == "zero":
            zhat_init = np.zeros(model.n_z)
        else:
            raise ValueError(f"zhat0={zhat0!r}: use 'exact', 'zero' or an array of length {model.n_z}")
    else:
        zhat_init = _vector("zhat0", zhat0, model.n_z)

    # one child SeedSequence per network (SeedSequence.spawn), made only where a schedule is drawn: a timing
    # law that draws nothing (kept in memo) needs none. A SeedSequence of the caller's is spawned from at
    # every run, as numpy's rule says (its next use gets other children); an int or None makes a local one
    if isinstance(seed, np.random.SeedSequence):
        # recorded with the run: the children it used are those of SeedSequence(entropy, spawn_key=spawn_key,
        # n_children_spawned=offset), which meta gives back (seed_entropy, seed_spawn_key, seed_children_offset)
        entropy, spawn_key, offset = seed.entropy, tuple(seed.spawn_key), int(seed.n_children_spawned)
        children = seed.spawn(len(model.nets))
    else:
        entropy, spawn_key, offset = (fresh_entropy() if seed is None else seed), (), 0
        children = None
    schedules = []
    for k_net, spec in enumerate(model.nets):
        net = spec.network
        key = ("schedule", spec.index, t_final)
        if key in memo:
            schedules.append(memo[key])
            continue
        if children is None:
            children = np.random.SeedSequence(entropy).spawn(len(model.nets))
        sch = schedule(net.timing, net.bounds, np.random.default_rng(children[k_net]), t_final, net.tau0,
                       where=f"network '{net.name}'")
        sch = (sch[0], arrival_times(*sch))                # (sampling instants, arrival instants)
        if isinstance(net.timing, (Constant, Trace)):       # draws no random numbers: the same for every seed
            memo[key] = sch
        schedules.append(sch)

    ekey = ("engine", engine, method)
    if ekey not in memo:
        memo[ekey] = _choose_engine(engine, method, model)
    used, prepared, reason, prep_s = memo[ekey]
    if used == "reference" and engine != "reference" and ("memory", t_final, store_every, "reference") not in memo:
        # a fallback keeps Python objects: more memory
        memo[("memory", t_final, store_every, "reference")] = _check_memory(model, t_final, store_every, "reference")
    if used == "fast":
        import time

        from .kernels import driver

        kern = driver.kernel_of(prepared[3], method)
        n_before = _compile_count(kern)
        t0 = time.perf_counter()

        z_fast = np.full(model.n_z, np.nan) if isinstance(zhat0, str) and zhat0 == "exact" else zhat_init
        try:                                          # NaN: the kernel makes e(0, 0) = 0 with its own arithmetic
            raw = driver.run(model, t_final, x0, z_fast, schedules, method=method, max_step=max_step, rtol=rtol,
                             atol=atol, max_norm=max_norm,
                           store_every=store_every, prepared=prepared, progress=progress)
        except _numba_typing_error() as err:
            if engine == "fast":
                raise
            # numba could not type the kernel with these user functions: fall back, once, and say why
            import warnings

            first = next((ln for ln in str(err).strip().splitlines() if ln.strip()), type(err).__name__)
            warnings.warn(FallbackWarning(f"the compiled engine cannot run this model, using the reference engine: "
                                          f"numba could not compile the closed loop ({first})"), stacklevel=3)
            memo[ekey] = ("reference", None, f"numba could not compile the closed loop ({first})", 0.0)
            return _run(model, memo, t_final, xp0=xp0, xr0=xr0, xc0=xc0, zhat0=zhat0, seed=seed, method=method,
                        max_step=max_step, rtol=rtol, atol=atol, max_norm=max_norm, progress=progress,
                        engine="reference", store_every=store_every)
        wall = time.perf_counter() - t0
        compiled = _compile_count(kern) > n_before
        raw["message"] = ("reached t_final" if raw["status"] == 0 else
                          evaluate.divergence_message(model, raw["x_final"], raw["t_end"], raw["j_end"], max_norm))
        if progress is not None:
            progress(raw["t_end"])
        # what compiling cost here: the user functions (prepare) and, when the kernel compiled in this call, the call
        raw["engine_info"] = {"engine": "fast", "fallback_reason": None, "kernel_compiled_now": compiled,
                              "compile_s": round(prep_s + (wall if compiled else 0.0), 3),
                              "kernel_cache": prepared[3].get("kernel_cache"),
                              # True: the kernel shared by all models of user functions ran this model's own
                              # small functions (nqcs.kernels.indirect); False: a kernel of the model's family
                              "kernel_shared": bool(prepared[3].get("kernel_shared"))}
        memo[ekey] = (used, prepared, reason, 0.0)          # compiled once: later runs pay nothing
    else:
        if zhat_init is None:
            # e(0,0) = 0: the received outputs equal the live ones, and u_c is computed from them
            z0, _ = evaluate.signals(model, 0.0, x0, np.zeros(model.n_z))
            zh = np.zeros(model.n_z)
            zh[: 2 * model.n_y] = z0[: 2 * model.n_y]
            zhat_init, _ = evaluate.signals(model, 0.0, x0, zh)
        raw = _rows_to_arrays(model, reference.run(
            model, t_final, x0, zhat_init, schedules, method=method, max_step=max_step, rtol=rtol, atol=atol,
            max_norm=max_norm, progress=progress, store_every=store_every))
        ev = raw["event_arrays"]
        raw["counts"] = log_counts(ev["network"], ev["kind"], ev["transmitted"], ev["saturated"], len(model.nets))
        raw["engine_info"] = {"engine": "reference", "fallback_reason": reason, "kernel_compiled_now": False,
                              "compile_s": round(prep_s, 3)}
    return raw, used, (entropy, spawn_key, offset)


def fresh_entropy() -> int:
    """128 bits from the operating system, as ``SeedSequence(None)`` draws them, taken from a pool of 64
    draws read at once (one ``os.urandom`` call costs about 12 µs here, a fortieth of the Python around a
    run). The pool is emptied in a forked child, which never reuses its parent's draws."""
    try:
        return _POOL.pop()
    except IndexError:
        raw = os.urandom(16 * 64)
        _POOL.extend(int.from_bytes(raw[k:k + 16], "little") for k in range(0, len(raw), 16))
        return _POOL.pop()


_POOL: list = []


def _empty_pool():
    _POOL.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_empty_pool)


def _compile_count(kern) -> int:
    """How many times ``kern`` was compiled in this process (loads from numba's disk cache do not count)."""
    if hasattr(kern, "compile_count"):             # nqcs.kernels.indirect: the shared kernel and its two functions
        return kern.compile_count()
    stats = getattr(kern, "stats", None)
    if stats is not None and getattr(stats, "cache_path", None):
        return sum(stats.cache_misses.values())
    return len(getattr(kern, "overloads", {}))


def _numba_typing_error():
    from numba.core.errors import TypingError

    return TypingError


def _choose_engine(engine, method, model):
    """``(engine, prepared, fallback reason, seconds spent preparing)``; warns when a requested compilation fails."""
    import time
    import warnings

    if engine == "reference":
        return "reference", None, None, 0.0
    if method not in ("rk4", "rk45"):
        if engine == "fast":
            warnings.warn(FallbackWarning(f"engine='fast' runs method='rk4' and 'rk45'; method={method!r} runs in "
                                          "the reference engine"), stacklevel=4)
        return "reference", None, f"method={method!r} runs in the reference engine", 0.0
    t0 = time.perf_counter()
    try:
        from .compile import pack
    except ImportError as err:  # pragma: no cover - numba is a dependency
        reason = f"numba is not available ({err})"
    else:
        try:
            return "fast", pack.prepare(model), None, time.perf_counter() - t0
        except pack.NotCompilable as err:
            reason = str(err)
    warnings.warn(FallbackWarning(f"the compiled engine cannot run this model, using the reference engine: {reason}"),
                  stacklevel=4)
    return "reference", None, reason, time.perf_counter() - t0


def _rows_to_arrays(model, raw):
    rows = raw["rows"]
    col = lambda k: [r[k] for r in rows]  # noqa: E731
    n, N = len(rows), len(model.nets)
    arrays = dict(
        t=np.array(col(0), dtype=float), j=np.array(col(1), dtype=np.int64),
        x=np.array(col(2), dtype=float).reshape(n, model.n_x),
        zhat=np.array(col(3), dtype=float).reshape(n, model.n_z), e=np.array(col(4), dtype=float).reshape(n, model.n_z),
        z=np.array(col(5), dtype=float).reshape(n, model.n_z), mu=np.array(col(6), dtype=float).reshape(n, model.n_mu),
        tau=np.array(col(7), dtype=float).reshape(n, N), kappa=np.array(col(8), dtype=np.int64).reshape(n, N),
        b=np.array(col(9), dtype=np.int64).reshape(n, N), m=np.array(col(10), dtype=float).reshape(n, model.n_z))
    ev = raw["events"]
    evcol = lambda k, dt: np.array([e[k] for e in ev], dtype=dt)  # noqa: E731
    events = dict(t=evcol(0, float), j=evcol(1, np.int64), network=evcol(2, np.int64), kind=evcol(3, np.int64),
                  node=evcol(4, np.int64), transmitted=evcol(5, bool), gamma=evcol(6, float),
                  saturated=evcol(7, bool))
    return {"arrays": arrays, "event_arrays": events, "status": raw["status"], "message": raw["message"],
            "mu_underflow": raw["mu_underflow"], "max_eta": raw["max_eta"]}


def _build_result(model, raw, options) -> SimulationResult:
    A, E = raw["arrays"], raw["event_arrays"]
    n_p, n_r = model.n_p, model.n_r
    X = A["x"]
    sysm = model.system
    meta = dict(
        options,
        status_code=raw["status"],
        message=raw["message"],
        network_names=[s.network.name for s in model.nets],
        node_names=[list(s.layout.node_names) for s in model.nets],
        protocols=[s.network.protocol.name for s in model.nets],
        triggers=[s.network.trigger.name for s in model.nets],
        network_signals=[list(s.layout.signals) for s in model.nets],
        state_labels={"x_p": list(sysm.plant.state_names), "x_r": list(sysm.reference.state_names),
                      "x_c": list(sysm.controller.state_names)},
        signal_labels=list(model.signal_labels),
        mu_labels=list(model.mu_labels),
        networked=[bool(v) for v in model.mask],
        mu_underflow=raw["mu_underflow"],
        engine_info=raw.get("engine_info"),
        max_tracking_error=None if raw["max_eta"] != raw["max_eta"] else float(raw["max_eta"]),
    )
    res = SimulationResult(
        t=A["t"], j=A["j"], x_p=X[:, :n_p].copy(), x_r=X[:, n_p:n_p + n_r].copy(), x_c=X[:, n_p + n_r:].copy(),
        z=A["z"], zhat=A["zhat"], e=A["e"], mu=A["mu"], tau=A["tau"], kappa=A["kappa"], b=A["b"].astype(np.int8),
        m=A["m"],
        event_t=E["t"], event_j=E["j"], event_network=E["network"], event_kind=E["kind"].astype(np.int8),
        event_node=E["node"], event_transmitted=E["transmitted"].astype(bool, copy=False), event_gamma=E["gamma"],
        event_saturated=E["saturated"].astype(bool, copy=False),
        meta=meta,
    )
    # what a plain "success" hides (an inert ETM, saturations, a lost loop); the same for both engines
    # because it reads only the event log, the stored points and the model
    meta["warnings"] = diagnose(model, res, raw.get("counts"))
    return res
