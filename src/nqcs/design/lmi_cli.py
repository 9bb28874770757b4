"""``nqcs design --lmi SCENARIO.toml --out DIR``: the LMI constants, bounds and the empirical interval, written.

Writes ``DIR/lmi.json``, ``DIR/lmi.md``, ``DIR/tradeoff_lmi.png`` and ``DIR/scenario_fragment.toml``.
Exit codes: 0 every network's own ``(T_i, Delta_i)`` in the scenario is certified, 1 it is not
(infeasible LMI, solver failure, unstable network-free loop, a failed check, Theorem 1
certifies no ``T_i`` at the scenario's delay, or the scenario's ``T_i`` is above the certified one), 2 invalid input (an unreadable or invalid scenario, a
model outside the linear setting, the ``[lmi]`` extra missing, a non-positive ``varrho``).
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ..fileio import save_figure, write_json, write_text

__all__ = ["design_lmi", "study", "PROTOCOLS"]

PROTOCOLS = ("round-robin", "try-once-discard")


def _with_protocol(system, protocol):
    nets = [dataclasses.replace(n, protocol=protocol) for n in system.networks]
    return dataclasses.replace(system, networks=nets)


def _horizon(form) -> float:
    """About 25 time constants of the slowest mode of the network-free loop, within [10, 1000] s."""
    slow = float(np.min(np.abs(np.linalg.eigvals(form.A11).real)))
    return float(min(1000.0, max(10.0, 25.0 / slow))) if slow > 0 else 1000.0


def _reference_at_rest(system, xr0) -> bool:
    """Does the reference stay where it starts (``x_r' = 0`` at ``x_r(0)``)?"""
    xr = np.asarray(xr0, float)
    uf = np.asarray(system.feedforward.h(0.0, np.empty(0), xr), float)
    dx = np.asarray(system.reference.f(0.0, xr, uf), float)
    return bool(np.linalg.norm(dx) <= 1e-12 * (1.0 + np.linalg.norm(xr)))


def guarantees(system, xr0) -> dict:
    """Per network: does Theorem 1's ISS bound (eq 30) give convergence of the tracking error, or a bound?

    The bound is ISS from ``(e_r, e_f)``. ``e_f`` (networked feedforward) enters the tracking error on
    any protocol; ``e_r`` (a networked reference output) enters through TOD's choice of node, which looks
    at ``(e_p, e_r)`` and not at ``e_p - e_r``. Both vanish when the reference is at rest.
    """
    at_rest = _reference_at_rest(system, xr0)
    out = {}
    for net, lay in zip(system.networks, system.layouts):
        why = []
        if not at_rest:
            if any(sig.startswith("uf") for sig in lay.signals):
                why.append("it carries u_f, whose error e_f moves with the reference")
            if getattr(net.protocol, "name", "") == "try-once-discard" and any(sig.startswith("yr") for sig in
                                                                                 lay.signals):
                why.append("TOD picks its node by (e_p, e_r), and e_r moves with the reference")
        out[net.name] = ({"kind": "converges", "why": "the reference is at rest or neither e_f nor TOD's e_r enters"}
                         if not why else
                         {"kind": "bounded (ISS from e_r, e_f)",
                          "why": "; ".join(why) + ": Theorem 1 bounds the tracking error by a gain of |(e_r, e_f)| "
                                 "(eq 30), which grows with T_i and the reference's speed; it need not converge"})
    return out


def study(system, initial, *, empirical: bool = True, varrho: float = 1e-3, varrho1: float | None = None) -> dict:
    """Everything ``nqcs design --lmi`` writes, as a dict (see :mod:`nqcs.design.lmi`).

    ``initial`` is ``(xp0, xr0, xc0)`` for the empirical runs. Raises what :func:`nqcs.design.lmi.solve`
    raises for the model as given; each protocol variant records its own failure instead.
    """
    from . import empirical as emp
    from . import lmi

    res = lmi.solve(system, varrho=varrho, varrho1=varrho1)
    doc = res.as_dict()
    xp0, xr0, xc0 = initial
    doc["by_protocol"] = {}
    doc["scenario_timing"] = [{"network": n.name, "T": float(n.T), "Delta": float(n.Delta)} for n in system.networks]
    guar = guarantees(system, xr0)
    for t in doc["theorem1"]:
        t["guarantee"] = guar.get(t["inputs"]["name"])
    for proto in PROTOCOLS:
        sysp = _with_protocol(system, proto)
        entry = {}
        try:
            r = res if all(n.protocol == proto for n in res.networks) else lmi.solve(sysp, varrho=varrho, varrho1=varrho1)
        except lmi.LMIError as err:
            doc["by_protocol"][proto] = {"error": str(err)}
            continue
        entry["networks"] = [{k: n.as_dict()[k] for k in ("name", "ell", "lambda", "M", "L", "gamma", "mati_ctn2007",
                                                         "tradeoff")}
                             for n in r.networks]
        entry["theorem1"] = [{k: t.get(k) for k in ("inputs", "certified", "T", "Delta", "reason", "tradeoff",
                                                                "max_Delta", "at_delay")}
                             for t in r.theorem1]
        gp = guarantees(sysp, xr0)
        for t in entry["theorem1"]:
            t["guarantee"] = gp.get(t["inputs"]["name"])
        if empirical:
            hz = _horizon(r.form)
            e = emp.largest_stable_interval(sysp, xp0=xp0, xr0=xr0, xc0=xc0, horizon=hz)
            if proto == "round-robin" and len(r.form.networks) == 1:
                e["h_exact_monodromy"] = emp.rr_largest_stable_interval(r.form)
            mati = [(n.mati_ctn2007, n.name) for n in r.networks if n.mati_ctn2007]
            e["certified_mati"], e["certified_mati_network"] = min(mati) if mati else (None, None)
            e["ratio_empirical_over_certified"] = (e["h"] / e["certified_mati"]
                                                   if e["h"] and e["certified_mati"] else None)
            if any(v["kind"] != "converges" for v in gp.values()):
                e["note"] = ("convergence is not what Theorem 1 promises here (ISS from e_r, e_f): the empirical "
                             "interval measures convergence and may lie below the certified one")
            elif e["h"] is not None and e["certified_mati"] and e["h"] < e["certified_mati"]:
                e["warning"] = (f"the simulation does not converge at the certified MATI {e['certified_mati']:.6g} "
                                f"(it does up to {e['h']:.6g}): report this as a bug")
            entry["empirical"] = e
        doc["by_protocol"][proto] = entry
    return doc


def _fmt(v, nd=5):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(v)
    return f"{v:.{nd}g}"


def _matrix_md(name, M) -> list[str]:
    M = np.asarray(M)
    out = [f"`{name}` ({M.shape[0]}x{M.shape[1]}):", "", "```"]
    out += ["  ".join(f"{v:10.4g}" for v in row) for row in M]
    return out + ["```", ""]


def _markdown(doc, source) -> str:
    L = [f"# Theorem 1 constants from LMIs: {source}", "",
         f"Solver {doc['solver']} ({doc['status']}), {doc['solve_s']:.3f} s; P > 0 with smallest eigenvalue "
         f"{doc['P_min_eig']:.4g}; largest eigenvalue of the LMI matrix at P and the certified gains, relative "
         f"to its norm, {doc['lmi_max_eig']:.2g} (0 up to the solver's accuracy; the gains are certified by the "
         "independent H-infinity check).", "",
         "## Emulation form", "", f"x = ({', '.join(doc['emulation_form']['state_names'])}), "
         f"e = ({', '.join(doc['emulation_form']['error_names'])}).", ""]
    for k in ("A11", "A12", "A21", "A22"):
        L += _matrix_md(k, doc["emulation_form"][k])
    L += ["## Constants and bounds", "",
          "| network | protocol | ell | lambda | M | L | gamma | H-inf check | MATI CTN2007 (closed form) | (ODE) | "
          "largest MAD of the trade-off |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n in doc["networks"]:
        hc = n["hinf_check"]
        chk = (f"H-inf {hc['hinf']:.6g}, rel. diff {hc['rel_diff']:.1e}" if "hinf" in hc else
               f"scaled norm {hc.get('scaled_norm', float('nan')):.6f} <= 1" if "scaled_norm" in hc else hc.get("note"))
        dmax = n["tradeoff"][-1][0] if n["tradeoff"] else None
        L.append(f"| {n['name']} | {n['protocol']} | {n['ell']} | {_fmt(n['lambda'])} | {_fmt(n['M'])} | "
                 f"{_fmt(n['L'])} | {_fmt(n['gamma'])} | {chk} | {_fmt(n['mati_ctn2007'])} | "
                 f"{_fmt(n['mati_ctn2007_ode'])} | {_fmt(dmax)} |")
    L += ["", "## Theorem 1 (eq 26-29) with these constants, time-triggered (rho_i = 0)", "",
          "Three certified pairs per network, each at its own phi_ib(0) (all in lmi.json): the largest T_i, the "
          "largest Delta_i, and the largest T_i whose Delta_i covers the scenario's own delay bound.", "",
          "| network | L_i0 | L_i1 | gamma_i0 | gamma_i1 | lambda_i | varrho_i0, varrho_i1 | largest T_i (Delta_i) | "
          "largest Delta_i (T_i) | scenario delay | T_i at that delay | scenario's T_i certified? |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    timing = {t["network"]: t for t in doc.get("scenario_timing", [])}
    for t in doc["theorem1"]:
        i = t["inputs"]
        md, ad = t.get("max_Delta") or {}, t.get("at_delay") or {}
        st = timing.get(i["name"], {})
        ok = (ad.get("T") is not None and st.get("T") is not None and st["T"] <= ad["T"])
        L.append(f"| {i['name']} | {_fmt(i['L0'])} | {_fmt(i['L1'])} | {_fmt(i['gamma0'])} | {_fmt(i['gamma1'])} | "
                 f"{_fmt(i['lam'])} | {_fmt(i['varrho0'])}, {_fmt(i['varrho1'])} | {_fmt(t['T'])} ({_fmt(t['Delta'], 2)}) "
                 f"| {_fmt(md.get('Delta'))} ({_fmt(md.get('T'))}) | {_fmt(ad.get('delay_required'))} | "
                 f"{_fmt(ad.get('T'))} | {_fmt(st.get('T'))}: {'yes' if ok else 'no'} |")
        if t.get("reason") and not t["certified"]:
            L.append(f"|  | reason: {t['reason']} |")
        if t.get("guarantee"):
            L.append(f"|  | what it guarantees: {t['guarantee']['kind']} ({t['guarantee']['why']}) |")
        if len(t.get("lambdas_tried", [])) > 1:
            L.append(f"|  | one node: every lambda_i in (0, 1) is valid; tried {t['lambdas_tried']}, best kept |")
    L += ["", "## Both protocols: certified against the largest stabilising constant interval", "",
          "| protocol | L | gamma | certified MATI (CTN2007) | Theorem 1: largest T_i / largest Delta_i | "
          "largest stable h (simulation) | "
          "exact (RR monodromy) | empirical / certified |", "|---|---|---|---|---|---|---|---|"]
    for proto, e in doc["by_protocol"].items():
        if "error" in e:
            L.append(f"| {proto} | - | - | - | - | - | - | {e['error']} |")
            continue
        emp_ = e.get("empirical", {})
        n0 = e["networks"]
        th = ", ".join(f"{_fmt(t['T'])} / {_fmt((t.get('max_Delta') or {}).get('Delta'))}" for t in e["theorem1"])
        L.append(f"| {proto} | {', '.join(_fmt(n['L']) for n in n0)} | {', '.join(_fmt(n['gamma']) for n in n0)} | "
                 f"{', '.join(_fmt(n['mati_ctn2007']) for n in n0)} | {th} | {_fmt(emp_.get('h'))} | "
                 f"{_fmt(emp_.get('h_exact_monodromy'))} | {_fmt(emp_.get('ratio_empirical_over_certified'), 3)} |")
    L += ["", "The simulation calls an interval stable when |(eta, x_c)| shrank by 100x from the first to the last "
          "fifth of the horizon (about 25 time constants of the slowest network-free mode), every network sampling "
          "at that one constant interval without delay; it is bisected to 0.1 % and compared with the smallest "
          "certified MATI of the networks.", "", "![MATI-MAD trade-off](tradeoff_lmi.png)", ""]
    return "\n".join(L)


def _figure(path, doc):
    from ..plotting import _plt, plain

    plt = _plt()
    names = [n["name"] for n in doc["networks"]]
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4.0), squeeze=False)
    colors = {"round-robin": "C0", "try-once-discard": "C1"}
    for ax, name in zip(axes[0], names):
        for proto, e in doc["by_protocol"].items():
            if "error" in e:
                continue
            for n in e["networks"]:
                if n["name"] == name and n["tradeoff"]:
                    d, t = zip(*n["tradeoff"])
                    ax.plot(d, t, "-", color=colors[proto], label=f"{proto}: Heemels et al. 2010")
            for t in e["theorem1"]:
                if t["inputs"]["name"] == name and t.get("tradeoff"):
                    d, T = zip(*t["tradeoff"])
                    ax.plot(d, T, "--o", ms=2.5, color=colors[proto],
                            label=f"{proto}: Theorem 1 (varrho={t['inputs']['varrho0']:g})")
        ax.set_xlabel("MAD Delta_i [s]")
        ax.set_ylabel("MATI / MASP T_i [s]")
        ax.set_title(plain(f"network '{name}': certified interval against delay"), fontsize=10)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no certified curve", transform=ax.transAxes, ha="center")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _fragment(doc, sc) -> str:
    """The scenario's networks at the certified intervals, as ``[[networks]]`` tables for ``nqcs run``."""
    nodes = {n.name: n.nodes for n in sc.networks}
    protos = {n["name"]: n["protocol"] for n in doc["networks"]}
    lines = ["# Written by nqcs design --lmi: the scenario's networks at what Theorem 1 certifies (rho_i = 0,",
             "# time-triggered), each at the largest T_i whose Delta_i covers the scenario's own delay bound.",
             "# Replace the scenario's [[networks]] tables with these to simulate the certified design.", ""]
    for t in doc["theorem1"]:
        name = t["inputs"]["name"]
        ad = t.get("at_delay") or {}
        if ad.get("T") is None:
            lines += [f"# network {name!r}: no certificate at the scenario's delay bound: {ad.get('reason')}", ""]
            continue
        lines += [f"# network {name!r}: T_i = {ad['T']:.6g} certified for delays up to {ad['Delta']:.6g} "
                  f"(phi_i0(0) = {ad['inputs']['phi0_0']:.6g}, phi_i1(0) = {ad['inputs']['phi1_0']:.6g})",
                  "[[networks]]", f"name = {json.dumps(name)}", f"protocol = {json.dumps(protos[name])}",
                  f'timing = {{ law = "constant", interval_max = {float(ad["T"])!r}, '
                  f'delay_max = {float(ad["delay_required"])!r} }}', "nodes = ["]
        for nd in nodes.get(name, []):
            lines.append(f"  {{ name = {json.dumps(nd.name)}, signals = {json.dumps(list(nd.signals))} }},")
        lines += ["]", ""]
    return "\n".join(lines)


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def design_lmi(path: Path, out: Path | None, console, *, empirical: bool = True, varrho0: float | None = None,
               varrho1: float | None = None) -> int:
    """The ``--lmi`` branch of ``nqcs design``; returns the exit code."""
    from rich.text import Text

    from ..scenario import ScenarioError, load_scenario

    def fail(msg, code):
        console.print(Text(msg, style="red"))
        return code

    try:
        import cvxpy  # noqa: F401
        import control  # noqa: F401
    except ImportError as err:
        return fail(f"nqcs design --lmi needs the [lmi] extra (cvxpy, clarabel, scs, control): "
                    f"pip install 'nqcs[lmi]' ({err})", 2)
    from . import lmi

    try:
        sc, system = load_scenario(path)
    except ScenarioError as err:
        return fail(str(err), 2)
    init = (sc.initial.xp0, sc.initial.xr0, sc.initial.xc0)
    for k, v in (("varrho0", varrho0), ("varrho1", varrho1)):
        if v is not None and not (math.isfinite(v) and v > 0):
            return fail(f"--{k}={v!r}: varrho must be a positive number (eq 28)", 2)
    try:
        doc = study(system, init, empirical=empirical, varrho=1e-3 if varrho0 is None else varrho0,
                    varrho1=varrho1)
    except lmi.NotLinearError as err:
        return fail(f"{path}: {err}", 2)
    except lmi.LMIError as err:
        return fail(f"{path}: no certificate: {err}", 1)
    doc["scenario"] = str(path)
    from rich.table import Table

    for proto, e in doc["by_protocol"].items():
        if "error" in e:
            console.print(Text(f"{proto}: {e['error']}", style="red"))
            continue
        table = Table(title=f"{proto}" + (" (the scenario's protocol)" if all(
            n["protocol"] == proto for n in doc["networks"]) else "") + f": constants from LMIs ({doc['solver']})")
        for col in ("network", "ell", "lambda", "M", "L", "gamma", "MATI CTN2007", "Thm 1: largest T_i",
                    "largest Delta_i", "T_i at the scenario's delay"):
            table.add_column(col, overflow="fold")  # wrap a long name, never cut it
        th = {t["inputs"]["name"]: t for t in e["theorem1"]}
        for n in e["networks"]:
            t = th.get(n["name"], {})
            md, ad = t.get("max_Delta") or {}, t.get("at_delay") or {}
            table.add_row(n["name"], str(n["ell"]), _fmt(n["lambda"]), _fmt(n["M"]), _fmt(n["L"]), _fmt(n["gamma"]),
                          _fmt(n["mati_ctn2007"]), _fmt(t.get("T")), _fmt(md.get("Delta")),
                          f"{_fmt(ad.get('T'))} (Delta <= {_fmt(ad.get('delay_required'))})")
        console.print(table)
        emp_ = e.get("empirical")
        if emp_:
            console.print(f"{proto}: largest stabilising constant interval (simulation, every network at it) "
                          f"{_fmt(emp_['h'])} s; smallest certified MATI {_fmt(emp_['certified_mati'])} s (network "
                          f"'{emp_['certified_mati_network']}'); ratio {_fmt(emp_['ratio_empirical_over_certified'], 3)}")
            for key in ("note", "warning"):
                if emp_.get(key):
                    console.print(Text(f"{proto}: {emp_[key]}", style="yellow" if key == "note" else "red"))
    th_by = {t["inputs"]["name"]: t for t in doc["theorem1"]}
    for st in doc["scenario_timing"]:
        t = th_by.get(st["network"])
        if t is None:
            console.print(f"network '{st['network']}': carries no signal of the error system (only e_f): no bound "
                          "applies to it")
            continue
        ad = t.get("at_delay") or {}
        if ad.get("T") is None:
            console.print(Text(f"network '{st['network']}': NOT certified at its delay bound {_fmt(st['Delta'])}: "
                               f"{ad.get('reason')}", style="red"))
        else:
            verdict = "certified" if st["T"] <= ad["T"] else "NOT certified (its T_i is larger)"
            console.print(f"network '{st['network']}': the scenario's T_i = {_fmt(st['T'])}, Delta_i = "
                          f"{_fmt(st['Delta'])} is {verdict}; Theorem 1 allows T_i <= {_fmt(ad['T'])} at that "
                          f"delay ({t.get('guarantee', {}).get('kind', '')})")
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "lmi.json", doc, default=_json_default)
        write_text(out / "lmi.md", _markdown(doc, path))
        _figure(out / "tradeoff_lmi.png", doc)
        write_text(out / "scenario_fragment.toml", _fragment(doc, sc))
        console.print(Text(f"wrote {out / 'lmi.json'}, {out / 'lmi.md'}, {out / 'tradeoff_lmi.png'} and "
                           f"{out / 'scenario_fragment.toml'}"))
    else:
        console.print("nothing written: give --out DIR for lmi.json, lmi.md, tradeoff_lmi.png and scenario_fragment.toml")
    bad = [t for t in doc["theorem1"] if not (t.get("at_delay") or {}).get("T")]
    timing = {st["network"]: st for st in doc["scenario_timing"]}
    over = [t for t in doc["theorem1"] if t not in bad and timing[t["inputs"]["name"]]["T"] > t["at_delay"]["T"]]
    if not doc["theorem1"] or bad:
        why = "; ".join(f"{t['inputs']['name']}: {(t.get('at_delay') or {}).get('reason') or t.get('reason')}"
                        for t in bad)
        console.print(Text(f"Theorem 1 certifies no T_i at the scenario's delay bound for: {why}", style="red"))
        return 1
    if over:
        why = "; ".join(f"{t['inputs']['name']}: T_i = {timing[t['inputs']['name']]['T']:.6g} > "
                        f"{t['at_delay']['T']:.6g}" for t in over)
        console.print(Text(f"the scenario's own sampling bound is larger than the certificate ({why}); "
                           "scenario_fragment.toml has the certified intervals", style="red"))
        return 1
    return 0
