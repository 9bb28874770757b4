"""The main job: the paper's numerical example end to end (``nqcs reproduce``).

Runs the Fig. 1 case (Round-Robin, ``T = 0.01``, ``Delta = 0.0015``, 23 time
units) and the Fig. 2 case (Try-Once-Discard, ``T = 0.014``, ``Delta = 0.0025``,
32 time units), each event-triggered and time-triggered, under both of Section
V's readings of ``W_i`` (:data:`nqcs.examples.robot_arms.W_READINGS`); a sweep of
the unstated ETM gain ``rho_i`` over ``(0, rho_bar_i)``; the paper's claims
checked on these runs (:mod:`nqcs.claims`); and Theorem 1 recomputed from one
consistent set of constants (:mod:`nqcs.design.report`). Every number written is
computed; the paper's are shown beside them under ``"paper"`` only.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .claims import CLAIMS, evaluate_claims
from .examples import robot_arms as ra
from .simulate import simulate
from .fileio import save_figure, write_json, write_text

__all__ = ["ReproduceOptions", "run_case", "reproduce", "CASE_IDS", "RHO_SWEEP", "VARIANTS", "network_tracking"]

CASE_IDS = ("rr-event", "rr-time", "tod-event", "tod-time")
#: The readings run side by side: Section V's two definitions of W_i, each with u_f sent to the plant
#: over the network (docs/paper-notes.md item 15: the printed F_eta contains e_f) and, labelled, with
#: u_f sent directly (e_f = 0, the special case named after Theorem 1). The first is the primary reading.
VARIANTS = {
    "example-text": {"w_reading": "example-text", "uf_over_network": True},
    "eq-33": {"w_reading": "eq-33", "uf_over_network": True},
    "example-text+uf-direct": {"w_reading": "example-text", "uf_over_network": False},
    "eq-33+uf-direct": {"w_reading": "eq-33", "uf_over_network": False},
}
PRIMARY = next(iter(VARIANTS))
#: rho_i / rho_bar_i of the sweep (all inside Theorem 1's range [0, 1)).
RHO_SWEEP = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


@dataclass(frozen=True)
class ReproduceOptions:
    """Everything the main job depends on (all documented in docs/paper-notes.md)."""

    rho_fraction: float = 0.5
    max_step: float = 1e-3
    xp0: tuple = ra.XP0
    xr0: tuple = ra.XR0
    rho_sweep: tuple = RHO_SWEEP
    save_results: bool = True
    horizon_scale: float = 1.0     # < 1 for quick checks only; the paper's job uses 1
    workers: int | None = None     # processes; None: all cores
    check_seeds: tuple = (0, 1, 2)
    track_tol: float = 1.0         # "still tracks": max |eta| over the last 5 s below this
    variants: tuple = tuple(VARIANTS)


def run_case(case_id: str, opts: ReproduceOptions = ReproduceOptions(), rho_fraction: float | None = None,
             variant: str = PRIMARY, store="full"):
    """Simulate one case of the main job under one of :data:`VARIANTS`; returns ``(case, result)``."""
    proto_key, trig = case_id.split("-")
    case = dict(ra.CASES[proto_key])
    case["horizon"] = case["horizon"] * opts.horizon_scale
    frac = opts.rho_fraction if rho_fraction is None else rho_fraction
    sysm = ra.build(case["protocol"], trig, T=case["T"], Delta=case["Delta"], rho_fraction=frac,
                    **VARIANTS[variant])
    res = simulate(sysm, case["horizon"], xp0=opts.xp0, xr0=opts.xr0, max_step=opts.max_step, seed=0, store=store)
    return case, res


def network_tracking(res, i: int) -> np.ndarray:
    """Arm ``i``'s ``|eta_i|``: :meth:`~nqcs.SimulationResult.network_tracking_error` of network ``i``."""
    return res.network_tracking_error(i)


def _md(text) -> str:
    """Text for a markdown table cell (a ``|`` would split the cell)."""
    return str(text).replace("|", "\\|")


def _last(res, horizon, v, window=5.0):
    return float(v[-1]), float(v[res.t >= horizon - window].max())


def _case_row(case_id, case, res):
    final, max5 = _last(res, case["horizon"], res.tracking_error_norm())
    nets = []
    for i, n in enumerate(res.network_names):
        f_i, m_i = _last(res, case["horizon"], network_tracking(res, i))
        nets.append({"name": n, "T": case["T"], "Delta": case["Delta"], "samples": int(res.samples[i]),
                     "transmissions": int(res.transmissions[i]), "final_tracking_error": f_i,
                     "max_tracking_error_last_5s": m_i})
    return {
        "id": case_id,
        "protocol": case["protocol"],
        "trigger": "event" if case_id.endswith("event") else "time",
        "horizon": case["horizon"],
        "status": res.status,
        "networks": nets,
        "final_tracking_error": final,
        "max_tracking_error_last_5s": max5,
        "warnings": list(res.meta.get("warnings", [])),
    }


# -- figures -----------------------------------------------------------------------------------
def _case_figure(path, case, runs, primary):
    """Tracking error per arm for every variant, the primary run's raster and the cumulative counts."""
    from .plotting import _plt, plot_raster

    plt = _plt()
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), gridspec_kw={"height_ratios": [2, 2, 1.6, 1.4]})
    styles = {"time": ("k", "--", 0.9), **{rd: (f"C{k}", "-", 1.0) for k, rd in enumerate(runs) if rd != "time"}}
    for arm, ax in enumerate(axes[:2]):
        for name, res in runs.items():
            col, ls, lw = styles[name]
            lab = "time-triggered" if name == "time" else f"event-triggered, {name}"
            ax.plot(res.t, network_tracking(res, arm), ls, color=col, lw=lw * 0.8, alpha=0.85,
                    label=f"{lab} ({int(res.transmissions[arm])} tx)")
        ax.set_ylabel(f"|eta_{arm + 1}| (arm {arm + 1})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=3, frameon=False)
        ax.set_xlim(0, case["horizon"])
    ax = axes[2]
    for name, res in runs.items():
        col, ls, _ = styles[name]
        for i in range(len(res.network_names)):
            tt = res.transmission_times(i)
            ax.step(tt, np.arange(1, tt.size + 1), where="post", color=col, ls=ls if i == 0 else ":", lw=1.0,
                    label=f"{'time-triggered' if name == 'time' else name}, {res.network_names[i]}")
    ax.set_ylabel("transmissions so far")
    ax.set_xlabel("t")
    ax.set_xlim(0, case["horizon"])
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6.5, ncol=3, loc="upper left")
    plot_raster(runs[primary], axes[3])
    axes[3].set_title(f"{primary}: {axes[3].get_title()}", fontsize=7)
    fig.suptitle(f"{case['paper_figure']} counterpart: {case['protocol']}, T = {case['T']}, Delta = {case['Delta']}")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


#: Markers of the readings in rho_sweep.png, in VARIANTS order: hollow and of different shapes, so that
#: readings lying on top of one another (eq-33 and eq-33+uf-direct, both on the time-triggered level) all show.
_SWEEP_MARKERS = ("o", "s", "^", "v", "D", "P")


def _sweep_fig(sweep, tt_fraction=1.0, near=0.02):
    """The rho sweep's figure (returned, not saved): one column per protocol, transmissions/samples above,
    max |eta_i| over the last 5 s below; one colour and marker per reading, one line style per network.

    The time-triggered level is a wide grey band under the lines. Where some reading stays within ``near``
    of it at every point of a panel, that panel gets an inset that zooms onto the band (those readings'
    lines and the level, in % of the samples), so that such a line does not read as the level itself.
    """
    from .plotting import _plt

    from matplotlib.lines import Line2D

    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True)
    readings = list(dict.fromkeys(r["reading"] for r in sweep))
    style = {rd: dict(color=f"C{k}", marker=_SWEEP_MARKERS[k % len(_SWEEP_MARKERS)], mfc="none", mew=1.1,
                      ms=6.5 if _SWEEP_MARKERS[k % len(_SWEEP_MARKERS)] == "s" else 5)
             for k, rd in enumerate(readings)}
    handles = [Line2D([], [], label=rd, **style[rd]) for rd in readings]
    handles += [Line2D([], [], color="gray", ls=ls, label=f"network {i + 1}") for i, ls in enumerate(("-", "--"))]
    handles.append(Line2D([], [], color="0.6", lw=6, alpha=0.45, label="time-triggered (every sample)"))
    for col, p in enumerate(("rr", "tod")):
        ax, ax2 = axes[0, col], axes[1, col]
        ax.axhline(tt_fraction, color="0.6", lw=6, alpha=0.45, zorder=0, label="time-triggered")
        on_level, curves = [], []
        for rd in readings:
            rows = sorted((r for r in sweep if r["protocol"] == p and r["reading"] == rd),
                          key=lambda r: r["rho_fraction"])
            if not rows:
                continue
            x = [r["rho_fraction"] for r in rows]
            fr_all = []
            for i in range(len(rows[0]["networks"])):
                ls = "-" if i == 0 else "--"
                name = rows[0]["networks"][i]["name"]
                fr = [r["networks"][i]["transmissions"] / r["networks"][i]["samples"] for r in rows]
                fr_all += fr
                curves.append((rd, x, fr, ls, name))
                ax.plot(x, fr, ls, lw=1.1, alpha=0.9, label=f"{rd}, {name}", **style[rd])
                ax2.semilogy(x, [r["networks"][i]["max_tracking_error_last_5s"] for r in rows], ls, lw=1.1,
                             label=f"{rd}, {name}", **style[rd])
            if min(fr_all) >= tt_fraction - near:
                on_level.append(rd)
        if on_level:
            ins = ax.inset_axes((0.5, 0.47, 0.48, 0.36))
            lo = min(min(fr) for rd, _, fr, _, _ in curves if rd in on_level)
            ins.axhline(100 * tt_fraction, color="0.6", lw=6, alpha=0.45, zorder=0)
            for rd, x, fr, ls, name in curves:
                if rd in on_level:
                    ins.plot(x, [100 * f for f in fr], ls, lw=1.0, label=f"{rd}, {name}", **style[rd])
            pad = max(0.1, 0.15 * 100 * (tt_fraction - lo))
            ins.set_ylim(100 * lo - pad, 100 * tt_fraction + pad)
            ins.set_xlim(ax.get_xlim())
            ins.tick_params(labelsize=6.5)
            ins.set_title("zoom on the time-triggered level, % of samples", fontsize=7)
            ins.grid(True, alpha=0.3)
        ax.set_ylim(0, 1.08)
        ax.set_title(ra.CASES[p]["protocol"] + f" (T = {ra.CASES[p]['T']})")
        ax.set_ylabel("transmissions / samples")
        ax.grid(True, alpha=0.3)
        ax2.set_xlabel("rho_i / rho_bar_i")
        ax2.set_ylabel("max |eta_i| over the last 5 s")
        ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle("The ETM across its certified gain range rho_i in (0, rho_bar_i) (eq 25-27)")
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return fig


def _sweep_figure(path, sweep, tt_fraction=1.0):
    """Write :func:`_sweep_fig` to ``path``."""
    from .plotting import _plt

    fig = _sweep_fig(sweep, tt_fraction)
    save_figure(fig, path, dpi=120)
    _plt().close(fig)


# -- tables ------------------------------------------------------------------------------------
def _md_table(by_reading, paper):
    """Table 1 with one transmissions column per reading, beside the paper's, then each network's
    |eta_i| per reading: the final value and the largest over the last 5 s."""
    rds = list(by_reading)
    head = ("| case | network | samples | " + " | ".join(f"transmissions, {r}" for r in rds) +
            " | transmissions (paper) | " + " | ".join(f"final abs(eta_i), {r}" for r in rds) + " | " +
            " | ".join(f"max abs(eta_i) last 5 s, {r}" for r in rds) + " |")
    out = [head, "|" + "---|" * (4 + 3 * len(rds))]
    for k, cid in enumerate(CASE_IDS):
        key = cid if cid.endswith("event") else "time"
        rows = [by_reading[r][k] for r in rds]
        for i, n in enumerate(rows[0]["networks"]):
            cells = [cid, n["name"], str(n["samples"])] + [str(r["networks"][i]["transmissions"]) for r in rows]
            cells.append(str(paper[key][i]))
            cells += [f"{r['networks'][i]['final_tracking_error']:.4g}" for r in rows]
            cells += [f"{r['networks'][i]['max_tracking_error_last_5s']:.4g}" for r in rows]
            out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


# -- executor ----------------------------------------------------------------------------------
class _Serial:
    """A stand-in for an executor that runs each job at once (``workers=1``)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args, **kw):
        from concurrent.futures import Future

        f = Future()
        f.set_result(fn(*args, **kw))
        return f


def _executor(workers: int):
    if workers == 1:
        return _Serial()
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers)


def _sweep_job(proto, frac, reading, opts):
    # every point, so that the sweep's run at the main job's rho gives Table 1's numbers exactly
    case, res = run_case(f"{proto}-event", opts, rho_fraction=frac, variant=reading)
    k = ra.etm_constants(proto, frac)
    nets = [{"name": n, "samples": int(res.samples[i]), "transmissions": int(res.transmissions[i]),
             "max_tracking_error_last_5s": _last(res, case["horizon"], network_tracking(res, i))[1]}
            for i, n in enumerate(res.network_names)]
    return {"protocol": proto, "reading": reading, "rho_fraction": frac, "rho": [c["rho"] for c in k],
            "status": res.status, "networks": nets, "warnings": [w["code"] for w in res.meta.get("warnings", [])]}


def _case_job(cid, variant, opts):
    return run_case(cid, opts, variant=variant)


def _time_variant(variant):
    """The variant whose time-triggered runs serve ``variant`` (W does not act without an ETM)."""
    route = VARIANTS[variant]["uf_over_network"]
    return next(v for v, d in VARIANTS.items() if d["uf_over_network"] == route)


def reproduce(out: Path | str, opts: ReproduceOptions = ReproduceOptions(),
              echo: Callable[[str], None] = print, progress: Callable[[int, int], None] | None = None) -> dict:
    """Run the main job and write everything under ``out``; returns the Table 1 document.

    Independent simulations run in ``opts.workers`` processes (every run is a
    pure function of its description and seed, so the result does not depend
    on the number of workers). ``progress(done, total)`` is called as each of
    the job's runs (cases, sweep, checks, bisections) comes back.
    """
    from .design import report as design_report
    from .design.checks import empirical_masp, run_point

    if not 0.0 < opts.horizon_scale <= 1.0:
        raise ValueError(f"horizon_scale={opts.horizon_scale!r} must lie in (0, 1]")
    readings = tuple(opts.variants)
    for rd in readings:
        if rd not in VARIANTS:
            raise ValueError(f"variant {rd!r}: use some of {list(VARIANTS)}")
    w_readings = tuple(dict.fromkeys(VARIANTS[rd]["w_reading"] for rd in readings
                                     if VARIANTS[rd]["uf_over_network"]))
    workers = opts.workers or os.cpu_count() or 1
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results").mkdir(exist_ok=True)
    t_start = time.perf_counter()
    design = design_report.compute(opts.rho_fraction)            # Theorem 1: fast, closed form
    plan = design_report.check_plan(design, opts, w_readings)
    results, timings = {}, {}
    time_variants = tuple(dict.fromkeys(_time_variant(rd) for rd in readings))
    jobs = [(cid, tv) for tv in time_variants for cid in CASE_IDS if cid.endswith("time")] + \
           [(cid, rd) for rd in readings for cid in CASE_IDS if cid.endswith("event")]
    with _executor(workers) as ex:
        f_cases = {(cid, rd): ex.submit(_case_job, cid, rd, opts) for cid, rd in jobs}
        f_sweep = [ex.submit(_sweep_job, p, frac, rd, opts) for rd in readings for p in ("rr", "tod")
                   for frac in opts.rho_sweep]
        f_checks = [ex.submit(run_point, **kw) for kw in plan["checks"]]
        f_emp = {key: ex.submit(empirical_masp, **kw) for key, kw in plan["empirical"].items()}
        total = len(jobs) + len(f_sweep) + len(f_checks) + len(f_emp)
        done = [0]

        def got(future):
            out_ = future.result()
            done[0] += 1
            if progress is not None:
                progress(done[0], total)
            return out_

        for n, (cid, rd) in enumerate(jobs, 1):
            case, res = got(f_cases[(cid, rd)])
            results[(cid, rd)] = (case, res)
            timings[f"{cid} ({rd})"] = time.perf_counter() - t_start
            if opts.save_results:
                res.save(out / "results" / (f"{cid}.npz" if rd == PRIMARY else f"{rd}-{cid}.npz"))
            tx = ", ".join(f"{nm} {int(res.transmissions[i])}/{int(res.samples[i])}"
                           for i, nm in enumerate(res.network_names))
            warn = [w["code"] + ("" if w["network"] is None else f"@{w['network']}")     # None: the whole loop
                    for w in res.meta.get("warnings", [])]
            echo(f"[{n}/{len(jobs)}] {cid} ({rd}): {res.status} after "
                 f"{time.perf_counter() - t_start:.1f} s; transmissions/samples {tx}"
                 + (f"; warnings: {', '.join(warn)}" if warn else ""))
        by_reading = {rd: [_case_row(cid, *results[(cid, _time_variant(rd) if cid.endswith("time") else rd)])
                           for cid in CASE_IDS] for rd in readings}
        table = {"reading": readings[0], "cases": by_reading[readings[0]], "paper": ra.PAPER_TABLE1,
                 "alternatives": [{"reading": rd, **VARIANTS[rd], "cases": by_reading[rd]} for rd in readings[1:]]}
        write_json(out / "table1.json", table)
        write_text(out / "table1.md", "# Table 1 counterpart\n\n" + _md_table(by_reading, ra.PAPER_TABLE1) + "\n")
        route = [rd for rd in readings if VARIANTS[rd]["uf_over_network"] == VARIANTS[readings[0]]["uf_over_network"]]
        for key in ("rr", "tod"):
            runs = {rd: results[(f"{key}-event", rd)][1] for rd in route}
            runs["time"] = results[(f"{key}-time", _time_variant(readings[0]))][1]
            _case_figure(out / ra.CASES[key]["figure"], ra.CASES[key], runs, readings[0])
        sweep = [got(f) for f in f_sweep]
        echo(f"rho sweep: {len(sweep)} runs done after {time.perf_counter() - t_start:.1f} s")
        checks = [got(f) for f in f_checks]
        echo(f"certified bounds simulated: {len(checks)} runs done after {time.perf_counter() - t_start:.1f} s")
        emp = {key: got(f) for key, f in f_emp.items()}
        echo(f"empirical MASP by bisection: {sum(len(e['points']) for e in emp.values())} runs done after "
             f"{time.perf_counter() - t_start:.1f} s")
    write_json(out / "rho_sweep.json", {"rho_fractions": list(opts.rho_sweep), "runs": sweep})
    _sweep_figure(out / "rho_sweep.png", sweep)
    claims = []
    for rd in readings:
        claims += evaluate_claims(by_reading[rd], [s for s in sweep if s["reading"] == rd], reading=rd,
                                  track_tol=opts.track_tol)
    write_json(out / "claims.json", claims)
    for c in claims:
        echo(f"claim {c['claim']} ({c['reading']}): {'holds' if c['holds'] else 'FAILS'}")
    design_md = design_report.write(out, design, checks, emp, opts)
    run_info = {"options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.__dict__.items()},
                "workers": workers,
                "etm_constants": {p: ra.etm_constants(p, opts.rho_fraction) for p in ("rr", "tod")},
                "elapsed_s": time.perf_counter() - t_start,
                "summaries": {f"{cid} ({rd})": res.summary() for (cid, rd), (_, res) in results.items()}}
    write_json(out / "run.json", run_info, default=_json_default)
    write_text(out / "report.md", _report(by_reading, sweep, claims, results, opts, timings, checks) + design_md)
    return table


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _verdict(claims, claim, reading):
    return next(c["holds"] for c in claims if c["claim"] == claim and c["reading"] == reading)


def _tx_pairs(cases, proto):
    """``"arm1 428 vs 2300"`` per network: event- against time-triggered transmissions."""
    ev, tt = cases[CASE_IDS.index(f"{proto}-event")], cases[CASE_IDS.index(f"{proto}-time")]
    return ", ".join(f"{ne['name']} {ne['transmissions']} vs {nt['transmissions']}"
                     for ne, nt in zip(ev["networks"], tt["networks"]))


def _saved(cases):
    """``"81.4 to 83.0 % fewer"``: the range over both protocols and every network of 1 - ET/TT transmissions."""
    f = [100 * (1 - ne["transmissions"] / nt["transmissions"]) for p in ("rr", "tod")
         for ne, nt in zip(cases[CASE_IDS.index(f"{p}-event")]["networks"],
                           cases[CASE_IDS.index(f"{p}-time")]["networks"]) if nt["transmissions"]]
    return f"{min(f):.1f} to {max(f):.1f} % fewer transmissions than time-triggered" if f else "no time-triggered count"


def _err_pairs(cases, proto):
    """``"arm1 1.786 vs 0.1739"`` per network: max |eta_i| over the last 5 s, event- against time-triggered."""
    ev, tt = cases[CASE_IDS.index(f"{proto}-event")], cases[CASE_IDS.index(f"{proto}-time")]
    return ", ".join(f"{ne['name']} {ne['max_tracking_error_last_5s']:.4g} vs {nt['max_tracking_error_last_5s']:.4g}"
                     for ne, nt in zip(ev["networks"], tt["networks"]))


def _headline(by_reading, claims, checks, track_tol) -> list[str]:
    """The opening lines of report.md: does the primary reading save transmissions, does it still track,
    and which reading does both -- every number from the runs of this job (``by_reading``: the case rows
    of table1.json per reading; ``claims``: claims.json; ``checks``: the runs at the certified bounds)."""
    rds = list(by_reading)
    prim, cases = rds[0], by_reading[rds[0]]
    saves, tracks = _verdict(claims, "et-saves", prim), _verdict(claims, "tracking-bounded", prim)
    name = {"rr": "Round-Robin", "tod": "TOD"}
    w_text = {"example-text": "W_i = omega_i |e_a| + |mu_i|", "eq-33": "W_i = |(e_eta, e_r, mu_i)|"}
    route = "u_f over the network" if VARIANTS[prim]["uf_over_network"] else "u_f sent directly"
    what = {(True, True): "saves transmissions and keeps tracking",
            (True, False): "saves transmissions but loses tracking",
            (False, True): "keeps tracking but does not save transmissions on every network",
            (False, False): "neither saves transmissions on every network nor keeps tracking"}[(saves, tracks)]
    warn = sorted({w["code"] for c in cases if c["trigger"] == "event" for w in c.get("warnings", [])})
    L = [f"**In short: the primary reading, {prim} ({w_text[VARIANTS[prim]['w_reading']]}, {route}), {what}** "
         f"(claims `et-saves` {'holds' if saves else 'fails'}, `tracking-bounded` {'holds' if tracks else 'fails'}"
         f" at tolerance {track_tol:g}"
         + (f"; warnings on its event-triggered runs: {', '.join(f'`{w}`' for w in warn)}" if warn else "")
         + f"). It sends {_saved(cases)}, and its tracking error is, per network:", ""]
    for p in ("rr", "tod"):
        L.append(f"* {name[p]}: transmissions event- vs time-triggered {_tx_pairs(cases, p)}; max |eta_i| over "
                 f"the last 5 s, event- vs time-triggered, {_err_pairs(cases, p)}.")
    at = [c for c in checks if c["w_reading"] == VARIANTS[prim]["w_reading"] and VARIANTS[prim]["uf_over_network"]]
    for p in dict.fromkeys(c["protocol"] for c in at):
        cs = [c for c in at if c["protocol"] == p]
        m = [c["max_tracking_error_last_window"] for c in cs]
        lost = sum("tracking-lost" in c.get("warnings", []) for c in cs)
        L.append(f"* {'also ' if not tracks else ''}at Theorem 1's certified bounds ({p}, T = {[round(t, 5) for t in cs[0]['T']]}): max |eta| over "
                 f"the last 5 s {min(m):.4g} to {max(m):.4g} in {len(cs)} runs ({sum(x <= track_tol for x in m)} "
                 f"within the tolerance, `tracking-lost` in {lost}).")
    both = [r for r in rds if _verdict(claims, "et-saves", r) and _verdict(claims, "tracking-bounded", r)]
    for r in both:
        cs = by_reading[r]
        L.append(f"* **{r} both saves and tracks** ({_saved(cs)}): " + "; ".join(
            f"{name[p]} transmissions {_tx_pairs(cs, p)}, max |eta_i| over the last 5 s {_err_pairs(cs, p)}"
            for p in ("rr", "tod")) + " (event- vs time-triggered).")
    if not tracks:
        L.append("* why the primary reading loses tracking: 'Deviations from the paper' below and "
                 "docs/paper-notes.md items 25 and 35.")
    if not both:
        L.append(f"* no reading both saves transmissions on every network and keeps tracking (tolerance "
                 f"{track_tol:g}).")
    for r in rds[1:]:
        if r not in both:
            cs = by_reading[r]
            L.append(f"* {r}: `et-saves` {'holds' if _verdict(claims, 'et-saves', r) else 'fails'}, "
                     f"`tracking-bounded` {'holds' if _verdict(claims, 'tracking-bounded', r) else 'fails'}; "
                     f"{_saved(cs)}: " + "; ".join(f"{name[p]} transmissions {_tx_pairs(cs, p)}"
                                                   for p in ("rr", "tod")) + " (event- vs time-triggered).")
    L.append("")
    return L


def _report(by_reading, sweep, claims, results, opts, timings, checks=()) -> str:
    c_rr, c_tod = ra.CASES["rr"], ra.CASES["tod"]
    rds = list(by_reading)
    prim = by_reading[rds[0]]
    k_rr = ra.etm_constants("rr", opts.rho_fraction)[0]
    eq33 = ra.w_reading_lambda("eq-33")
    lines = [
        "# nqcs reproduction of Ren, Dimarogonas & Jungers, Section V",
        "",
        *_headline(by_reading, claims, checks, opts.track_tol),
        "Two coupled single-link robot arms (eq 31-32), one network per arm with three nodes "
        "(`q_i1`, `q_i2`, `u_i`), zoom-quantized, constant sampling intervals and delays, "
        "the ETM of eq (25) with phi_i = |eta_i|^2 and two readings of W_i. Generated by `nqcs reproduce`; every "
        "number below is computed by this run, the paper's appear only in the columns marked *paper*.",
        "",
        "## What was run",
        "",
        f"* Fig. 1 case: {c_rr['protocol']}, T_i = {c_rr['T']}, Delta_i = {c_rr['Delta']}, horizon {prim[0]['horizon']}.",
        f"* Fig. 2 case: {c_tod['protocol']}, T_i = {c_tod['T']}, Delta_i = {c_tod['Delta']}, horizon "
        f"{prim[2]['horizon']}.",
        f"* each event-triggered (rho_i = {opts.rho_fraction} rho_bar_i) and time-triggered (every sample "
        "transmitted).",
        "* **two readings of W_i**, because Section V defines it twice: *example-text*, the text's "
        f"W_i = omega_i |e^i_a| + |mu_i| with e_a = (e_eta, e_c) and omega_i = {k_rr['omega']:g} (the midpoint of "
        "(0, (1 - max Omega)/max n) = (0, 0.5)), used for Round-Robin too (the paper gives no W for RR); and "
        "*eq-33*, W_i = |(e_eta, e_r, mu_i)| as in eq (33).",
        "* **two routes of u_f to the plant**: over the network in node u_i (the printed F_eta contains c_i e_f; "
        "docs/paper-notes.md item 15), and, labelled *+uf-direct*, directly (e_f = 0, the special case the paper "
        "names after Theorem 1). The example-text W has no e_f term, so its ETM cannot see a stale feedforward.",
        f"* the primary reading (`table1.json`'s `cases`) is {rds[0]}; the others are under `alternatives`: "
        f"{', '.join(rds[1:])}.",
        "* the constants of Theorem 1 are one consistent set of readings (see the Theorem 1 section and "
        "docs/paper-notes.md): gamma_i0 = sqrt(pi + varrho_i0 D_i^2) as printed (not the printed value 22.94), "
        f"lambda_i = sqrt(2/3) for both protocols, derived for the example-text W. eq-33: {eq33['reason']} "
        f"({eq33['detail']}); its runs use the same ETM gains, but no T_i, Delta_i is certified for it.",
        f"* x_p(0) = {tuple(opts.xp0)}, x_r(0) = {tuple(opts.xr0)}, held values start exact (e(0,0) = 0), "
        "first sample after one interval (tau_i(0,0) = 0).",
        "* quantizers: uniform, error bound n = 0.8, unbounded range; zoom mu_0 = 1, Omega = 0.6 at every arrival "
        "(the paper's rule: the jump G_2i of eq 17 applies Omega_i at every arrival instant, whether its sample was "
        "transmitted or not, so mu shrinks alike in the event- and time-triggered runs and underflows at the same "
        "time; docs/paper-notes.md items 5 and 11).",
        f"* flows: classical RK4, at most {opts.max_step} per step, every flow ending exactly on the next event.",
        "",
        "ETM constants used (computed; see `run.json` and docs/paper-notes.md):",
        "",
        "| protocol | network | D_i | M_i | lambda_i | gamma_i0 | Lbar_i0 (inferred) | rho_bar_i | rho_i | "
        "lambda_bar_i | threshold rho_i lambda_bar_i / gamma_i0 |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for p in ("rr", "tod"):
        for k in ra.etm_constants(p, opts.rho_fraction):
            lines.append(f"| {ra.CASES[p]['protocol']} | {k['network']} | {k['D']:.4f} | {k['M']:.4f} | "
                         f"{k['lambda']:.4f} | {k['gamma0']:.4f} | {k['L_bar0']:.4f} | {k['rho_bar']:.4f} | "
                         f"{k['rho']:.4f} | {k['lambda_bar']:.4f} | {k['rho'] * k['lambda_bar'] / k['gamma0']:.3g} |")
    lines += [
        "",
        "A sample is skipped when gamma_i0 W_i^2 < rho_i lambda_bar_i |eta_i|^2, i.e. when W_i^2 is below the "
        "threshold times |eta_i|^2.",
        "",
        "## Figures",
        "",
        f"![Fig. 1 counterpart]({c_rr['figure']})",
        "",
        f"![Fig. 2 counterpart]({c_tod['figure']})",
        "",
        "## Table 1: transmissions, beside the paper's",
        "",
        "Tracking columns are per network: |eta_i| of that network's arm (final, and largest over the last 5 s).",
        "",
        _md_table(by_reading, ra.PAPER_TABLE1),
        "",
    ]
    lines += ["## Claims", "",
              "Each claim of the paper about its example, tested on the runs above (`claims.json`); "
              f"tracking tolerance {opts.track_tol:g} on max |eta_i| over the last 5 s.", "",
              "| claim | " + " | ".join(rds) + " | what it stands for |",
              "|---|" + "---|" * len(rds) + "---|"]
    for cid, text in CLAIMS.items():
        cells = []
        for r in rds:
            c = next(x for x in claims if x["claim"] == cid and x["reading"] == r)
            cells.append("**holds**" if c["holds"] else "**fails**")
        lines.append(f"| {cid} | " + " | ".join(cells) + f" | {_md(text)} |")
    lines += ["", "Evidence:", ""]
    for c in claims:
        lines.append(f"* {c['claim']}, {c['reading']}: {c['evidence']}")
    lines += ["", "## Diagnostics of the runs", "",
              "nqcs's run diagnostics (`result.warnings`): an ETM that never skips a sample, a network that never "
              "transmits, quantizer saturation, tracking lost (max |eta| over the last tenth of the horizon above "
              "its initial value).", "",
              "| case | W reading | warnings |", "|---|---|---|"]
    for (cid, rd), (_, res) in results.items():
        warn = res.meta.get("warnings", [])
        txt = "; ".join(f"`{w['code']}` {w['network'] or ''}: {w['message']}" for w in warn) or "none"
        lines.append(f"| {cid} | {rd} | {_md(txt)} |")
    lines += [
        "",
        "Saturations (|z| > m mu) and the time at which mu underflowed to 0 under the paper's zoom rule:",
        "",
        "| case | W reading | network | saturations | mu underflow at t |",
        "|---|---|---|---|---|",
    ]
    for (cid, rd), (_, res) in results.items():
        for n in res.summary()["networks"]:
            u = n["mu_underflow_t"]
            lines.append(f"| {cid} | {rd} | {n['name']} | {n['saturations']} | "
                         f"{'never' if u is None else f'{u:.4g}'} |")
    lines += [
        "",
        "## The ETM across rho_i",
        "",
        f"Transmissions / samples and max |eta_i| over the last 5 s for rho_i / rho_bar_i in "
        f"{list(opts.rho_sweep)} (`rho_sweep.json`), compiled engine, both readings:",
        "",
        "![rho sweep](rho_sweep.png)",
        "",
        "| protocol | W reading | rho_i / rho_bar_i | transmissions (arm1, arm2) | samples | max abs(eta_i) last 5 s |",
        "|---|---|---|---|---|---|",
    ]
    for s in sorted(sweep, key=lambda r: (r["protocol"], r["reading"], r["rho_fraction"])):
        lines.append(f"| {s['protocol']} | {s['reading']} | {s['rho_fraction']} | "
                     f"{[n['transmissions'] for n in s['networks']]} | {[n['samples'] for n in s['networks']]} | "
                     f"{[round(n['max_tracking_error_last_5s'], 3) for n in s['networks']]} |")
    tt = {p: by_reading[rds[0]][CASE_IDS.index(f"{p}-time")] for p in ("rr", "tod")}
    ev = {(p, r): by_reading[r][CASE_IDS.index(f"{p}-event")] for p in ("rr", "tod") for r in rds}
    lines += [
        "",
        "## Deviations from the paper, and why",
        "",
        "* **Sample counts.** The paper states 2000 transmissions for both time-triggered cases; sampling every "
        f"T_i over the stated horizons gives {tt['rr']['networks'][0]['samples']} ({tt['rr']['horizon']:g}/{c_rr['T']}) "
        f"and {tt['tod']['networks'][0]['samples']} ({tt['tod']['horizon']:g}/{c_tod['T']}) samples. nqcs reports what "
        "it simulates.",
        "* **Savings and tracking.** "
        + "; ".join(f"{r}: RR transmits {[n['transmissions'] for n in ev[('rr', r)]['networks']]}, TOD "
                    f"{[n['transmissions'] for n in ev[('tod', r)]['networks']]} (paper 887/1448 and 1606/1838), "
                    f"max |eta_i| over the last 5 s RR "
                    f"{[round(n['max_tracking_error_last_5s'], 3) for n in ev[('rr', r)]['networks']]}, TOD "
                    f"{[round(n['max_tracking_error_last_5s'], 3) for n in ev[('tod', r)]['networks']]}"
                    for r in rds)
        + f" (time-triggered: RR {[round(n['max_tracking_error_last_5s'], 3) for n in tt['rr']['networks']]}, TOD "
        f"{[round(n['max_tracking_error_last_5s'], 3) for n in tt['tod']['networks']]}). The trigger is relative: "
        "Gamma_i compares the network-induced error with the *tracking* error, so once |eta_i| grows, fewer "
        "samples are sent, which lets |eta_i| grow further (docs/paper-notes.md, 'the relative trigger'). "
        "Neither case's T_i is certified by Theorem 1 under the consistent constants (see below), so the theorem "
        "promises nothing for these runs.",
        "* **eq (33)** as printed (Gamma = -b gamma W^2 + (1-b) rho lambda_bar |eta|^2 >= 0) is non-negative at "
        "every sampling instant (b_i = 0) and would transmit always; nqcs uses eq (25) with phi_i = |eta_i|^2 and "
        "both readings of W_i.",
        "* **Controller sign.** The two printed versions of u_c disagree with each other and with F_eta; nqcs uses "
        "the one that gives F_eta (eta_i2' = -eta_i1 - eta_i2 + coupling without networks).",
        "* **Unstated parameters** (b_ij, initial states, quantizer range, mu_0, rho_i, omega_i, Lbar_i0, node "
        "contents) are documented defaults; see docs/paper-notes.md for each reading and its reason.",
        "* **Tracking.** The feedforward u_f^i = 5 sin 5t travels over the network to the plant (F_eta contains "
        "e_f), so the tracking error is ISS-bounded by the held-feedforward error and does not converge to zero; "
        "the paper's Theorem 1 claims exactly this ISS property from (e_r, e_f).",
        "",
        "Runs finished after (s, wall clock, runs in parallel): "
        + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()),
        "",
    ]
    return "\n".join(lines)
