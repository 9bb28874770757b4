"""What a worker does with a chunk of runs: pure functions of the chunk (picklable), one row per run.

A chunk is ``{"context": ..., "points": {index: (doc, model_key)}, "runs": [run, ...]}`` (see
:func:`make_chunks`). A worker process validates and compiles each model once
(:data:`_MODELS`, keyed by the model fields of the document the run simulates: its point's
document with the run's random draws, so that a model is never used for a run whose
resolved scenario it was not built from) and runs the compiled engine keeping only
the event log and the end points (:func:`nqcs.simulate.simulate_prepared`, as
:func:`nqcs.simulate_batch` does). Whatever a run raises becomes its row's ``status =
"error"`` and ``message`` (a ``sys.exit()`` in a user function too: ``"SystemExit: 5"``); only
``KeyboardInterrupt`` stops a chunk.
"""
from __future__ import annotations

import json
import time

import numpy as np

__all__ = ["run_chunk", "make_chunks", "metrics", "BASE_COLUMNS"]

#: The columns every row has (besides its parameters and per-network metrics).
BASE_COLUMNS = ("key", "run", "point", "replicate", "seed", "status", "message", "warnings", "engine",
                "nqcs_version", "model_hash", "wall_s", "final_tracking_error", "max_tracking_error")

#: Compiled models of this worker process: the canonical JSON of the model fields of the document simulated
#: (every table but ``initial``) -> (scenario, system, model, memo, model hash).
_MODELS: dict = {}
_MAX_MODELS = 64


def make_chunks(plan, runs, chunk_size: int):
    """The runs in chunks of ``chunk_size``, each with the point documents it needs (and only those)."""
    ctx = plan.context()
    out = []
    for i in range(0, len(runs), chunk_size):
        part = runs[i:i + chunk_size]
        pts = {r.point: plan.points[r.point] for r in part}
        out.append({"context": ctx,
                    "points": {k: (p.doc, p.model_key) for k, p in pts.items()},
                    "runs": [_run_tuple(r) for r in part]})
    return out


def _run_tuple(r):
    return {"key": r.key, "run": r.index, "point": r.point, "replicate": r.replicate, "seed": r.seed,
            "overrides": r.overrides, "params": r.params, "model_key": r.model_key}


def run_chunk(chunk) -> list[dict]:
    """Every run of a chunk, in order; one row (a dict of column -> value) per run."""
    ctx = chunk["context"]
    fps, rows = {}, []
    for r in chunk["runs"]:
        doc = chunk["points"][r["point"]][0]
        fp = None                        # the model's cache key: the point's, unless a draw changes a model field
        if all(path[0] == "initial" for path, _ in r["overrides"]):
            fp = fps.get(r["point"]) or fps.setdefault(r["point"], _model_fingerprint(doc))
        rows.append(run_one(ctx, doc, r, fp))
    return rows


def run_doc(point_doc, r) -> dict:
    """The scenario document run ``r`` simulates: its point's document with the run's random draws."""
    from .spec import assign

    doc = point_doc
    for path, v in r["overrides"]:
        doc = assign(doc, tuple(path), v)
    return doc


def run_one(ctx, point_doc, r, fp=None) -> dict:
    t0 = time.perf_counter()
    seed = {"entropy": r["seed"][0], "spawn_key": list(r["seed"][1])}
    row = {"key": r["key"], "run": r["run"], "point": r["point"], "replicate": r["replicate"],
           "seed": json.dumps(seed, separators=(",", ":")), "nqcs_version": ctx["version"]}
    row.update({k: _plain(v) for k, v in r["params"].items()})
    try:
        doc = run_doc(point_doc, r)
        ss = np.random.SeedSequence(seed["entropy"], spawn_key=tuple(seed["spawn_key"]))
        if ctx["kind"] == "masp":
            from .masp import bisect_point

            row.update(bisect_point(ctx, doc, ss))
        else:
            row.update(_simulate(ctx, doc, r["model_key"], ss, fp))
    except KeyboardInterrupt:                   # Ctrl-C (or the sweep's SIGTERM): the study stops, no row
        raise
    except BaseException as err:  # noqa: BLE001 - one failing run is a row, never the end of the study: an
        # exception, and a sys.exit() (SystemExit) or a GeneratorExit in a user function too
        row.update(status="error", message=f"{type(err).__name__}: {err}"[:2000])
    row.setdefault("message", "")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _plain(v):
    return v if isinstance(v, (int, float, str, type(None))) else json.dumps(v)


def _model_fingerprint(doc) -> str:
    """What the compiled model of ``doc`` depends on, as a cache key: every table but the initial states."""
    from .plan import canonical

    return canonical({k: v for k, v in doc.items() if k != "initial"})


def prepared(ctx, doc, model_key, fp=None):
    """The validated scenario, system, compiled model, memo and model hash of ``doc`` (once per worker).

    Cached by the model fields of ``doc`` itself, not by the plan's ``model_key`` alone: a model built
    from another document (a point's without the run's random draws) can never serve this run.
    """
    from ..compile import compile_model
    from ..scenario import parse_scenario_doc

    fp = fp or _model_fingerprint(doc)        # (given by run_chunk: the point's, when no draw changes the model)
    hit = _MODELS.get(fp)
    if hit is not None:
        return hit
    # the plan validated the point in full; the checks simulate repeats are left out (they compile the model too)
    sc, system = parse_scenario_doc(doc, "scenario", base_dir=ctx["base_dir"], run_checks=False)
    model = compile_model(system)
    if len(_MODELS) >= _MAX_MODELS:                  # a long grid: keep the memory of a worker bounded
        _MODELS.pop(next(iter(_MODELS)))
    # the model's hash: of the resolved scenario's model fields (the plan's model key), equal in every process
    # (a pickle of the system is not: it differs between a CLI process and another)
    _MODELS[fp] = (sc, system, model, {}, model_key[:16])
    return _MODELS[fp]


def warm_up(chunk) -> None:
    """Build the first run's model and call its kernel for one step, in this process (errors are left to the run).

    The sweep's own process calls it before starting workers: a kernel compiles once into the disk caches
    the workers load, and a forked worker starts with the model built. One step only: a user function that
    fails later in a run fails in a worker, where it is a row, never here.
    """
    from ..simulate import simulate_prepared

    ctx, r = chunk["context"], chunk["runs"][0]
    doc = run_doc(chunk["points"][r["point"]][0], r)           # with the run's random draws, as the run has it
    try:
        sc, system, model, memo, _ = prepared(ctx, doc, r["model_key"])
        sim = sc.simulation
        simulate_prepared(system, model, memo, min(sim.horizon, sim.max_step or 1e-3), xp0=sc.initial.xp0,
                          xr0=sc.initial.xr0, xc0=sc.initial.xc0, seed=0, max_step=sim.max_step,
                          max_norm=sim.max_norm, engine=sim.engine, method=sim.method, rtol=sim.rtol, atol=sim.atol)
    except KeyboardInterrupt:
        raise
    except BaseException:  # noqa: BLE001 - the run itself reports what is wrong (in a worker), a sys.exit() too
        pass


def _simulate(ctx, doc, model_key, ss, fp=None) -> dict:
    from ..simulate import _build_result, simulate_prepared

    sc, system, model, memo, mhash = prepared(ctx, doc, model_key, fp)
    ini, sim = doc.get("initial", {}), sc.simulation
    raw, used = simulate_prepared(system, model, memo, sim.horizon, xp0=ini.get("xp0"), xr0=ini.get("xr0"),
                                  xc0=ini.get("xc0"), seed=ss, max_step=sim.max_step, max_norm=sim.max_norm,
                                  engine=sim.engine, method=sim.method, rtol=sim.rtol, atol=sim.atol)
    res = _build_result(model, raw, {"t_final": float(sim.horizon)})
    out = {"status": res.status, "message": res.message, "engine": used, "model_hash": mhash,
           "warnings": ",".join(w["code"] for w in res.warnings)}
    out.update(metrics(res))
    return out


def metrics(res) -> dict:
    """The stored numbers of one result: tracking errors, and per network and per node the counts.

    ``samples[<net>]``, ``transmissions[<net>]``, ``saturations[<net>]``, ``mu_underflow_t[<net>]`` (the
    first time a zoom parameter underflowed to 0, or None), ``max_inter_transmission[<net>]`` (the largest
    time between two consecutive transmissions; None with fewer than two), and per node
    ``samples[<net>.<node>]`` (chosen by the protocol), ``transmissions[<net>.<node>]``,
    ``saturations[<net>.<node>]``; ``samples`` and ``transmissions`` summed over the networks.
    """
    eta = res.tracking_error_norm()
    mte = res.meta.get("max_tracking_error")
    out = {"final_tracking_error": float(eta[-1]) if eta.size else None,
           "max_tracking_error": None if mte is None else float(mte)}
    # one pass over the event log per network (the SimulationResult methods, fused: this runs for every run)
    samp = res.event_kind == 0
    tot_s = tot_t = 0
    for i, name in enumerate(res.network_names):
        sel = samp & (res.event_network == i)
        nodes, tx, sat = res.event_node[sel], res.event_transmitted[sel], res.event_saturated[sel]
        k = len(res.node_names[i])
        ns, nt, nsat = (np.bincount(nodes, minlength=k), np.bincount(nodes[tx], minlength=k),
                        np.bincount(nodes[sat], minlength=k))
        S, T = int(sel.sum()), int(tx.sum())
        tot_s, tot_t = tot_s + S, tot_t + T
        out[f"samples[{name}]"] = S
        out[f"transmissions[{name}]"] = T
        out[f"saturations[{name}]"] = int(sat.sum())
        u = res.meta["mu_underflow"][i]
        out[f"mu_underflow_t[{name}]"] = None if u is None else float(u)
        tt = res.event_t[sel][tx]
        out[f"max_inter_transmission[{name}]"] = float(np.max(np.diff(tt))) if tt.size >= 2 else None
        for j, node in enumerate(res.node_names[i]):
            out[f"samples[{name}.{node}]"] = int(ns[j])
            out[f"transmissions[{name}.{node}]"] = int(nt[j])
            out[f"saturations[{name}.{node}]"] = int(nsat[j])
    out["samples"] = tot_s
    out["transmissions"] = tot_t
    return out
