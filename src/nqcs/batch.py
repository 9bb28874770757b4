"""Many runs at once: ``simulate_batch(...) -> pandas.DataFrame``, one compact row per run.

A batch is a list of runs, each a pure function of its description and seed:
a system (or a builder called with one parameter set per run), initial states
and a seed. The runs are spread over processes (all cores by default); each
worker compiles its model once and runs the compiled engine keeping only the
event log's counts and the end points, so a run's memory does not grow with
what a full trajectory would hold.

Columns of the table: ``run``, ``seed``, the parameters (one column per key),
``status``, ``final_tracking_error`` (``|x_p - x_r|`` at ``t_final``; ``|y_p - y_r|`` where the
reference's state dimension differs from the plant's), ``max_tracking_error`` (over every point of
the hybrid time domain; NaN where the dimensions differ, since only the end points are kept),
``samples[<network>]``, ``transmissions[<network>]`` and ``warnings``, the codes of the
run diagnostics (:mod:`nqcs.diagnostics`) joined by commas (empty when there is none;
``tracking-lost`` is never reported here, since a batch keeps only the end points).
"""
from __future__ import annotations

import math
import os
from typing import Callable, Sequence

import numpy as np

from .networks import NetworkedSystem

__all__ = ["simulate_batch"]


def _per_run(name, value, n_runs, width):
    if value is None:
        return [None] * n_runs
    a = np.asarray(value, dtype=float)
    if a.ndim == 1:
        return [a] * n_runs
    if a.ndim != 2 or a.shape[0] != n_runs:
        raise ValueError(f"{name} must have shape ({width},) or ({n_runs}, {width}), got {a.shape}")
    return list(a)


#: Columns the table owns; a parameter may not take one of these names.
RESERVED = ("run", "seed", "spawn_key", "status", "message", "engine", "final_tracking_error", "max_tracking_error",
            "warnings", "nqcs_version", "model_hash")


def simulate_batch(system: NetworkedSystem | Callable[..., NetworkedSystem], t_final: float, *, xp0, xr0,
                   xc0=None, seeds: Sequence[int] | None = None, params: Sequence[dict] | None = None,
                   n_runs: int | None = None, workers: int | None = None, max_step: float | None = None,
                   max_norm: float = 1e8, engine: str = "auto", progress: bool = False, chunksize: int | None = None,
                   seed_root: int = 0, method: str = "rk4", rtol: float = 1e-10, atol: float = 1e-12):
    """Run many simulations in parallel; return a pandas DataFrame, one row per run.

    Parameters
    ----------
    system : NetworkedSystem or callable
        One system for every run, or a picklable builder ``build(**p)`` called
        with each parameter set of ``params``.
    t_final : float
    xp0, xr0, xc0 : array_like
        Shape ``(n,)`` (the same for every run) or ``(n_runs, n)``.
    seeds : sequence of int, optional
        One seed per run (whole numbers >= 0); a seed may repeat only over runs that differ otherwise
        (parameters, initial states): the same run twice is refused, as in a scenario file
        (:func:`nqcs.simulate.duplicate_seeds`). Default: run ``k`` gets the ``k``-th child of
        ``SeedSequence(seed_root)`` (``SeedSequence.spawn``), recorded in the ``spawn_key``
        column; ``nqcs.simulate(..., seed=np.random.SeedSequence(seed_root, spawn_key=(k,)))``
        redoes it.
    params : sequence of dict, optional
        One parameter set per run (needs a builder as ``system``).
    n_runs : int, optional
        Needed only when nothing else says how many runs there are.
    workers : int, optional
        Processes (default: all cores; ``1`` runs in this process).
    engine : {"auto", "fast", "reference"}
        As in :func:`nqcs.simulate`.
    method, max_step, rtol, atol, max_norm
        As in :func:`nqcs.simulate` (``max_step=None``: 1e-3 for RK4, no bound for the adaptive methods).
    progress : bool
        Show a progress bar (rich).
    seed_root : int
        The root of the spawned seeds when ``seeds`` is not given.

    Every run is a row, whatever happens to it: a run whose builder or inputs raise has
    ``status = "error"`` and the exception in ``message``; the options are validated as in
    :func:`nqcs.simulate` before anything runs. A worker process that dies (``os._exit`` or a
    crash in a user function, the out-of-memory killer) breaks its pool: the finished rows are
    kept, the runs it took with it run again in a fresh pool and, if that breaks too, one at a time,
    so that only the run that ends its process is an ``"error"`` row saying so (with ``workers=1``
    everything runs in this process, which such a run ends). A system or builder that cannot be
    sent to worker processes (a lambda, a local function) runs in this process, with a warning.
    Each row carries ``nqcs_version`` and
    ``model_hash`` (of the system the run used).
    """
    import pandas as pd

    from .simulate import _package_version, check_options, check_seed, duplicate_seeds

    if seeds is not None:
        seeds = list(seeds)                      # a generator is fine: it is read once, here
    for name, v in (("workers", workers), ("chunksize", chunksize), ("n_runs", n_runs)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise ValueError(f"simulate_batch: {name}={v!r} must be a whole number >= 1")
    probs = check_options(t_final=t_final, max_step=max_step, max_norm=max_norm, engine=engine, method=method,
                          rtol=rtol, atol=atol, seeds=seeds if seeds is not None else (),
                          run_keys=range(len(seeds or ())))   # repeats: against the runs' inputs, below
    if probs:
        raise ValueError("simulate_batch: " + "; ".join(m for _, m in probs))
    check_seed(seed_root, "seed_root")
    if params is not None:
        for k, p in enumerate(params):
            if not isinstance(p, dict):
                raise TypeError(f"simulate_batch: params[{k}] must be a dict of keyword arguments, got {p!r}")
            bad = sorted(key for key in p if key in RESERVED or str(key).startswith(("samples[", "transmissions[")))
            if bad:
                raise ValueError(f"simulate_batch: params[{k}] uses the column name(s) {bad}, which the table "
                                 f"owns ({list(RESERVED)}); rename the parameter")

    if params is not None and isinstance(system, NetworkedSystem):
        raise ValueError("params needs a builder: pass system=build with build(**p) -> NetworkedSystem")
    if params is None and not isinstance(system, NetworkedSystem):
        raise TypeError(f"system must be a NetworkedSystem, or a builder together with params; got {system!r}")
    sizes = {len(params) if params is not None else None, len(seeds) if seeds is not None else None,
             n_runs}
    for v in (xp0, xr0, xc0):
        if v is not None and np.ndim(v) == 2:
            sizes.add(np.shape(v)[0])
    sizes.discard(None)
    if len(sizes) > 1:
        raise ValueError(f"the per-run inputs disagree on the number of runs: {sorted(sizes)}")
    if not sizes:
        raise ValueError("say how many runs: give n_runs, seeds, params, or per-run initial states")
    n = sizes.pop()
    if n < 1:
        raise ValueError(f"n_runs={n} must be at least 1")
    plist = [None] * n if params is None else [dict(p) for p in params]
    xp, xr, xc = (_per_run("xp0", xp0, n, "n_p"), _per_run("xr0", xr0, n, "n_r"), _per_run("xc0", xc0, n, "n_c"))
    if seeds is None:
        root = np.random.SeedSequence(seed_root)
        seeds = [(None, child) for child in root.spawn(n)]
    else:
        # the rule scenario files follow: a seed may repeat only over runs that differ otherwise
        dup = duplicate_seeds(seeds, [(_params_key(plist[k]), _row_key(xp[k]), _row_key(xr[k]), _row_key(xc[k]))
                                      for k in range(n)])
        if dup:
            raise ValueError(f"simulate_batch: seeds: {dup}")
        seeds = [(int(sd), int(sd)) for sd in seeds]
    jobs = [(k, seeds[k], plist[k], xp[k], xr[k], xc[k]) for k in range(n)]
    workers = workers or os.cpu_count() or 1
    chunksize = chunksize or max(1, min(256, math.ceil(n / (4 * workers))))
    chunks = [jobs[i:i + chunksize] for i in range(0, n, chunksize)]
    from .simulate import default_max_step

    opts = dict(t_final=float(t_final), max_step=float(default_max_step(method) if max_step is None else max_step),
                max_norm=float(max_norm), engine=engine, method=method, rtol=float(rtol), atol=float(atol),
                version=_package_version())
    parallel = workers > 1 and len(chunks) > 1
    if parallel:
        why = _unpicklable(system, plist)
        if why:
            import warnings

            warnings.warn(f"simulate_batch: {why}; the {n} runs run one after another in this process (define the "
                          "builder and the model's functions at module level to use worker processes, or pass "
                          "workers=1 to silence this)", RuntimeWarning, stacklevel=2)
            parallel = False
    rows = []
    bar = _progress(progress, n)
    if not parallel:
        for ch in chunks:
            rows.extend(_run_chunk(system, ch, opts))
            bar(len(ch))
    else:
        # the first run here: it compiles (or loads) the kernel and leaves it in the disk caches, so the
        # workers load it instead of each compiling it again (nqcs.kernels.generated)
        rows.extend(_run_chunk(system, chunks[0][:1], opts))
        bar(1)
        rest = [j for ch in chunks for j in ch][1:]
        lost = _in_pool(system, [rest[i:i + chunksize] for i in range(0, len(rest), chunksize)], opts, workers,
                        rows, bar)
        if lost:    # a worker died and the pool with it: its runs once more, one per task, in a fresh pool
            lost = sorted((job for job, _ in lost), key=lambda j: j[0])
            lost = _in_pool(system, [[j] for j in lost], opts, min(workers, len(lost)), rows, bar)
        if lost:    # again: one worker, runs in order, so the run its process died in is known
            _isolate(system, sorted((job for job, _ in lost), key=lambda j: j[0]), opts, rows, bar)
    bar(None)
    rows.sort(key=lambda r: r["run"])
    return pd.DataFrame(rows)


def _row_key(a):
    return None if a is None else np.ascontiguousarray(a, dtype=float).tobytes()


def _unpicklable(system, plist):
    """Why the system (or builder) and the parameters cannot be sent to worker processes, or ``None``."""
    import pickle

    try:
        pickle.dumps((system, plist))
    except Exception as err:  # noqa: BLE001 - a lambda, a local function, an open file, ...
        what = "the builder" if not isinstance(system, NetworkedSystem) else "the system"
        return f"{what} or its parameters cannot be sent to worker processes ({type(err).__name__}: {err})"
    return None


def _isolate(system, jobs, opts, rows, bar):
    """Run ``jobs`` one after another in a one-worker pool; where its process dies, that run is an error row (the
    runs before it finished, the ones after it go to a fresh pool), until every run is a row."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    pending = list(jobs)
    while pending:
        broken = []
        with ProcessPoolExecutor(max_workers=1) as ex:
            futs = [ex.submit(_run_chunk, system, [j], opts) for j in pending]
            for job, f in zip(pending, futs):
                try:
                    rows.extend(f.result())
                except BrokenProcessPool as err:
                    broken.append((job, err))
                    continue
                except Exception as err:  # noqa: BLE001 - a result that cannot come back
                    rows.append(_failed_row(job, opts, f"the run's result could not come back from its worker: "
                                                       f"{type(err).__name__}: {err}"))
                bar(1)
        if not broken:
            return
        (job, err), pending = broken[0], [j for j, _ in broken[1:]]
        rows.append(_failed_row(job, opts, f"the process running it died ({type(err).__name__}: {err}), three "
                                           "times, the last time alone: the run ends its process (os._exit, a "
                                           "crash in native code, the out-of-memory killer)"))
        bar(1)


def _failed_row(job, opts, message) -> dict:
    return {**_row_head(job), "status": "error", "message": message, "nqcs_version": opts["version"]}


def _in_pool(system, chunks, opts, workers, rows, bar):
    """Run ``chunks`` in a fresh process pool, appending their rows; returns ``[(job, error)]`` of the runs whose
    worker died (the whole pool breaks then: BrokenProcessPool) or whose result could not come back."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    lost = []
    with ProcessPoolExecutor(max_workers=workers) as ex:
        futs = {ex.submit(_run_chunk, system, ch, opts): ch for ch in chunks}
        for f in as_completed(futs):
            ch = futs[f]
            try:
                rows.extend(f.result())
                bar(len(ch))
            except BrokenProcessPool as err:
                lost.extend((job, err) for job in ch)
            except Exception as err:  # noqa: BLE001 - a result that cannot be sent back: those runs are rows
                rows.extend(_failed_row(job, opts, f"the run's result could not come back from its worker: "
                                                   f"{type(err).__name__}: {err}") for job in ch)
                bar(len(ch))
    return lost


def _progress(enabled, total):
    if not enabled:
        return lambda k: None
    from rich.progress import Progress

    prog = Progress()
    task = prog.add_task("simulations", total=total)
    prog.start()

    def step(k):
        if k is None:
            prog.stop()
        else:
            prog.advance(task, k)

    return step


_WORKER_CACHE: dict = {}


def _prepared(system, p):
    """Compile a system once per worker process (keyed by the builder and its parameters)."""
    from .compile import compile_model

    key = (id(system), _params_key(p))
    hit = _WORKER_CACHE.get(key)
    if hit is not None and hit[0] is system:
        return hit[1:]
    sysm = system if p is None else system(**p)
    model = compile_model(sysm)
    _WORKER_CACHE[key] = (system, sysm, model, {}, _model_hash(sysm))
    return _WORKER_CACHE[key][1:]


def _params_key(p):
    """A cache key for a parameter set: the hash of its pickle (a repr abbreviates long arrays with '...')."""
    import hashlib
    import pickle

    if not p:
        return None
    try:
        return hashlib.sha256(pickle.dumps(sorted(p.items(), key=lambda kv: str(kv[0])))).hexdigest()
    except Exception:  # noqa: BLE001 - unpicklable values: never share a model
        return object()


def _model_hash(sysm) -> str:
    """A short content hash of a system (its pickle): equal systems give equal hashes in every process."""
    import hashlib
    import pickle

    try:
        return hashlib.sha256(pickle.dumps(sysm)).hexdigest()[:16]
    except Exception:  # noqa: BLE001 - an unpicklable piece (a lambda): no hash rather than no run
        return ""


def _row_head(job) -> dict:
    """The bookkeeping columns and the parameters of a run's row."""
    k, (seed_col, _), p = job[0], job[1], job[2]
    row = {"run": k, "seed": seed_col, "spawn_key": k if seed_col is None else None}
    if p:
        row.update(p)
    return row


def _run_chunk(system, chunk, opts):
    # a system compiled by an earlier batch in this process may have been changed since (its params dict
    # mutated in place): checked once per chunk against the content hash it was compiled from
    hit = _WORKER_CACHE.get((id(system), None))
    if hit is not None and hit[0] is system and hit[4] != _model_hash(system):
        del _WORKER_CACHE[(id(system), None)]
    out = []
    for job in chunk:
        row = _row_head(job)
        try:
            row.update(_run_one(system, job, opts))
        except Exception as err:  # noqa: BLE001 - one failing run is a row, never the end of the batch
            row.update(status="error", message=f"{type(err).__name__}: {err}", nqcs_version=opts["version"])
        out.append(row)
    return out


def _run_one(system, job, opts):
    from .simulate import _build_result, simulate_prepared

    k, (_, seed), p, xp0, xr0, xc0 = job
    sysm, model, memo, model_hash = _prepared(system, p)
    raw, used = simulate_prepared(sysm, model, memo, opts["t_final"], xp0=xp0, xr0=xr0, xc0=xc0, seed=seed,
                                  max_step=opts["max_step"], max_norm=opts["max_norm"], engine=opts["engine"],
                                  method=opts["method"], rtol=opts["rtol"], atol=opts["atol"])
    row = {"nqcs_version": opts["version"], "model_hash": model_hash}
    E = raw["event_arrays"]
    X = raw["arrays"]["x"]
    row["status"] = "success" if raw["status"] == 0 else "diverged"
    row["message"] = raw["message"]
    row["engine"] = used
    if model.n_p == model.n_r:
        d = X[-1, :model.n_p] - X[-1, model.n_p:model.n_p + model.n_r]
    else:                                   # the tracking error is y_p - y_r then (SimulationResult.eta)
        Z = raw["arrays"]["z"]
        d = Z[-1, :model.n_y] - Z[-1, model.n_y:2 * model.n_y]
    row["final_tracking_error"] = float(np.sqrt(d @ d))
    row["max_tracking_error"] = raw["max_eta"]
    samp = E["kind"] == 0
    for i, spec in enumerate(model.nets):
        sel = samp & (E["network"] == i)
        row[f"samples[{spec.network.name}]"] = int(sel.sum())
        row[f"transmissions[{spec.network.name}]"] = int((sel & E["transmitted"]).sum())
    # the run diagnostics of nqcs.diagnostics (only the end points are kept: no tracking-lost check)
    res = _build_result(model, raw, {"t_final": float(opts["t_final"])})
    row["warnings"] = ",".join(w["code"] for w in res.warnings)
    return row
