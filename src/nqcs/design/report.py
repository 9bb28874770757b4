"""Theorem 1 on the paper's example: constants, MASP/MAD, trade-off and simulation checks for ``nqcs reproduce``.

Writes ``constants.json``, ``masp_mad.json``, ``tradeoff.json``, ``tradeoff.png``,
``design_checks.json``, ``empirical_masp.png`` and returns the markdown section
of ``report.md``. Every number is computed; the paper's printed values are
shown beside them.
"""
from __future__ import annotations

import math
from pathlib import Path

from . import theorem1 as design
from ..fileio import save_figure, write_json
from ..examples import robot_arms as ra

__all__ = ["compute", "check_plan", "write", "PROTOCOLS"]

PROTOCOLS = {"rr": "round-robin", "tod": "try-once-discard"}
#: The reading of W whose lambda_i the example's constants are derived for (Section V's text,
#: :func:`nqcs.examples.robot_arms.arm_constants`); a certificate belongs to this reading only.
CONSTANTS_READING = "example-text"


def _gap(printed, certified):
    return None if printed is None or not certified else printed / certified


def _net_design(kw: dict, printed: dict, i: int) -> dict:
    entry = {"network": kw["name"], "inputs": dict(kw),
             "paper": {"T": printed["T_i"][i], "Delta": printed["Delta_i"][i], "phi_0": printed["phi_i0(0)"][i]}}
    try:
        c = design.NetworkConstants(**kw)
    except ValueError as err:
        entry.update(valid_input=False, input_error=str(err), computed=None)
        c = None
    else:
        entry.update(valid_input=True, input_error=None, computed=design.masp_mad(c).as_dict())
    # the trade-off and the best admissible phi(0): phi(0) set to a valid value only to build the constants
    base = dict(kw)
    if c is None:
        lb = design.lambda_bar(kw["lam"], kw["rho"], kw["gamma0"], kw["L_bar0"])
        mid = 0.5 * (1.0 + 1.0 / (lb * math.sqrt(1 + max(kw["varrho0"], kw["varrho1"]))))
        base.update(phi0_0=mid, phi1_0=mid)
    cb = design.NetworkConstants(**base)
    tr = design.tradeoff(cb)
    entry["tradeoff"] = tr
    best = tr["T"][0] if tr["T"] else None
    # the largest certified Delta over every admissible phi(0) (the last point of the trade-off curve)
    best_delta = max((d for d, t in zip(tr["Delta"], tr["T"]) if t is not None), default=None)
    entry["optimized"] = {"T_at_Delta_0": best, "phi_choice": tr["phi_choice"][0] if tr["phi_choice"] else None,
                          "Delta_max": best_delta, "reason": tr.get("reason")}
    comp = entry["computed"]
    entry["gap"] = {"T_printed_over_certified": _gap(entry["paper"]["T"], comp and comp["T"]),
                    "Delta_printed_over_certified": _gap(entry["paper"]["Delta"], comp and comp["Delta"]),
                    "T_printed_over_best": _gap(entry["paper"]["T"], best),
                    "Delta_printed_over_best": _gap(entry["paper"]["Delta"], best_delta)}
    return entry


def _by_reading(entry: dict, readings: dict) -> dict:
    """The certificate of ``entry`` under each reading of W: only a reading with an admissible
    ``lambda_i`` (the one the constants were computed with) has one; the others are *not certified*."""
    comp, out = entry["computed"], {}
    for rd, lw in readings.items():
        row = {"lambda_formula": lw["lambda"], "detail": lw["detail"]}
        if not lw["admissible"]:
            row.update(certified=False, T=None, Delta=None, reason=lw["reason"])
        elif not math.isclose(lw["lambda"], entry["inputs"]["lam"], rel_tol=1e-12):
            raise ValueError(f"{entry['network']}: the constants use lambda_i = {entry['inputs']['lam']:.6g}, the "
                             f"{rd} W gives {lw['lambda']:.6g}; a certificate needs its own reading's constants")
        else:
            ok = bool(comp and comp["certified"])
            row.update(certified=ok, T=comp["T"] if ok else None, Delta=comp["Delta"] if ok else None,
                       reason=None if ok else (entry["input_error"] or comp["reason"]))
        out[rd] = row
    return out


def compute(rho_fraction: float = 0.5, readings=ra.W_READINGS) -> dict:
    """Constants tables and Theorem 1 bounds for both protocols, and each reading of W's certificate.

    ``readings`` maps every reading of W to :func:`~nqcs.examples.robot_arms.w_reading_lambda`; each
    ``masp_mad`` entry's ``by_reading`` says under which reading its ``T_i, Delta_i`` are certified.
    """
    out = {"constants": [], "masp_mad": [], "readings": {rd: ra.w_reading_lambda(rd) for rd in readings}}
    if not out["readings"].get(CONSTANTS_READING, {}).get("admissible"):
        raise ValueError(f"the example's constants are derived for the {CONSTANTS_READING} W; include it")
    for key, proto in PROTOCOLS.items():
        out["constants"].extend(ra.constants_table(key, rho_fraction))
        printed = ra.PRINTED[proto]
        for i, kw in enumerate(ra.theorem1_inputs(key, rho_fraction)):
            entry = _net_design(kw, printed, i)
            entry["protocol"] = proto
            entry["by_reading"] = _by_reading(entry, out["readings"])
            out["masp_mad"].append(entry)
    return out


def _certified(designed, proto, reading=CONSTANTS_READING):
    """``(T, Delta)`` per network if every network of ``proto`` is certified under ``reading``, else None."""
    ent = [e for e in designed["masp_mad"] if e["protocol"] == proto]
    if all(e["by_reading"][reading]["certified"] for e in ent):
        return (tuple(e["by_reading"][reading]["T"] for e in ent),
                tuple(e["by_reading"][reading]["Delta"] for e in ent))
    return None


def _not_certified_reason(designed, reading):
    """The reason a reading of W has no certificate at all (no admissible lambda_i), else None."""
    return designed["readings"][reading]["reason"]


def _empirical_base(designed, proto, reading):
    """What the empirical MASP of ``(proto, reading)`` searches from, and whether the ratio is a conservatism.

    Returns ``(base T, Delta, kind)``; ``kind`` is ``"certified"`` (this reading's certificate: the
    ratio is the theorem's conservatism), ``"other"`` (a reading without a certificate starts from the
    example-text certificate's T_i: a starting point only, no ratio) or ``"case"`` (the case's T_i).
    """
    cert = _certified(designed, proto, reading)
    if cert is not None:
        return cert[0], cert[1], "certified"
    other = _certified(designed, proto) if _not_certified_reason(designed, reading) else None
    if other is not None:
        return other[0], other[1], "other"
    case = ra.CASES[next(k for k, p in PROTOCOLS.items() if p == proto)]
    return (case["T"], case["T"]), case["Delta"], "case"


def check_plan(designed: dict, opts, readings=ra.W_READINGS) -> dict:
    """Which simulations check the bounds: keyword arguments for the workers, for each reading of W.

    ``empirical`` is keyed by ``(protocol, reading)``.
    """
    checks, emp = [], {}
    for key, proto in PROTOCOLS.items():
        case = ra.CASES[key]
        for rd in readings:
            cert = _certified(designed, proto, rd)      # None under a reading without an admissible lambda_i
            if cert is not None:
                T, D = cert
                for timing, seed in [("constant", 0)] + [("uniform", s) for s in opts.check_seeds]:
                    checks.append(dict(protocol=key, T=T, Delta=D, timing=timing, seed=seed, w_reading=rd,
                                       horizon=case["horizon"] * opts.horizon_scale, rho_fraction=opts.rho_fraction))
            base, delta, _ = _empirical_base(designed, proto, rd)
            emp[(proto, rd)] = dict(protocol=key, T_base=base, Delta=delta, track_tol=opts.track_tol,
                                    horizon=max(15.0 * opts.horizon_scale, 6.0), rho_fraction=opts.rho_fraction,
                                    w_reading=rd)
    return {"checks": checks, "empirical": emp}


def _tradeoff_plot(path, designed):
    from ..plotting import _plt

    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, proto in zip(axes, PROTOCOLS.values()):
        any_curve = False
        for e in (x for x in designed["masp_mad"] if x["protocol"] == proto):
            tr = e["tradeoff"]
            pts = [(d, t) for d, t in zip(tr["Delta"], tr["T"]) if t is not None]
            if pts:
                any_curve = True
                line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-o", ms=3,
                                label=f"{e['network']}: nqcs, best phi(0)")
                color = line.get_color()
            else:
                color = None
            ax.plot([e["paper"]["Delta"]], [e["paper"]["T"]], "x", ms=8, color=color,
                    label=f"{e['network']}: paper (printed)")
            if e["computed"] and e["computed"]["certified"]:
                ax.plot([e["computed"]["Delta"]], [e["computed"]["T"]], "s", ms=6, color=color, mfc="none",
                        label=f"{e['network']}: nqcs, printed phi(0)")
        if not any_curve:
            ax.text(0.5, 0.5, "no certified (T, Delta):\n(29a) fails at tau = 0\nfor every admissible phi(0)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=9)
        ax.set_title(proto)
        ax.set_xlabel("MAD Delta_i")
        ax.xaxis.set_major_locator(plt.MaxNLocator(5))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("MASP T_i (nqcs: largest certified; x: printed)")
    fig.suptitle("Theorem 1: MASP-MAD trade-off (eq 28-29)")
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _empirical_plot(path, emp):
    from ..plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for (proto, rd), e in emp.items():
        pts = sorted((p["T"][0], p["max_tracking_error_last_window"]) for p in e["points"])
        ax.semilogy([p[0] for p in pts], [p[1] for p in pts], "o-" if rd == "example-text" else "s--", ms=4,
                    label=f"{proto}, W {rd} (arm 1's T)")
    tol = next(iter(emp.values()))["track_tol"]
    ax.axhline(tol, color="k", lw=0.8, ls="--", label=f"tracking tolerance {tol}")
    ax.set_xlabel("constant sampling interval T_1 (T_2 scaled alike)")
    ax.set_ylabel("max |eta| over the last 5 s")
    ax.set_title("Empirical MASP: how large T_i may grow before the loop stops tracking", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _f(v, fmt=".4g"):
    return "-" if v is None else format(v, fmt)


def _md(text) -> str:
    """Text for a markdown table cell (a ``|`` would split the cell)."""
    return str(text).replace("|", "\\|")


def write(out: Path, designed: dict, checks: list, emp: dict, opts) -> str:
    """Write the design artefacts; return the markdown section for report.md."""
    out = Path(out)
    consts = [{k: r[k] for k in ("protocol", "network", "name", "formula", "computed", "paper", "match", "used",
                                 "conflict")}
              for r in designed["constants"]]
    write_json(out / "constants.json", consts)
    mm = []
    for e in designed["masp_mad"]:
        comp = e["computed"]
        mm.append({"protocol": e["protocol"], "network": e["network"], "inputs": e["inputs"],
                   "valid_input": e["valid_input"], "input_error": e["input_error"],
                   "computed": None if comp is None else {k: comp[k] for k in
                                                          ("certified", "T", "Delta", "reason", "T_29a",
                                                           "Delta_29b", "lambda_bar", "rho_bar")},
                   "optimized_phi0": e["optimized"], "paper": e["paper"], "gap": e["gap"],
                   "certified_for": CONSTANTS_READING, "by_reading": e["by_reading"]})
    write_json(out / "masp_mad.json", mm)
    write_json(out / "tradeoff.json",
               [{"protocol": e["protocol"], "network": e["network"], **e["tradeoff"]} for e in designed["masp_mad"]])
    _tradeoff_plot(out / "tradeoff.png", designed)
    by_proto = {}
    for c in checks:
        by_proto.setdefault((c["protocol"], c["w_reading"]), []).append(c)
    run_readings = list(dict.fromkeys([rd for _, rd in emp] + [rd for _, rd in by_proto]))
    uncert = {rd: _not_certified_reason(designed, rd) for rd in run_readings if _not_certified_reason(designed, rd)}
    emp_doc = []
    for (proto, rd), e in emp.items():
        kind = _empirical_base(designed, proto, rd)[2]
        emp_doc.append({**e, "base": kind, "certificate": uncert.get(rd),
                        "ratio_empirical_over_base": None if kind == "other" else e.get("scale"),
                        "conservatism": e.get("scale") if kind == "certified" else None})
    check_doc = {"bound_on_tracking_error": 10.0,
                 "checks": [{"protocol": p, "w_reading": rd, "runs": cs} for (p, rd), cs in by_proto.items()],
                 "not_certified": [{"w_reading": rd, "reason": r, "detail": designed["readings"][rd]["detail"]}
                                   for rd, r in uncert.items()],
                 "empirical_masp": emp_doc}
    write_json(out / "design_checks.json", check_doc)
    _empirical_plot(out / "empirical_masp.png", emp)

    L = ["", "## Theorem 1: constants, MASP and MAD, recomputed", "",
         "Each constant of Section V computed from the paper's formulas, beside the printed value "
         "(`constants.json`). The rows marked *used* are one set of readings consistent with every printed "
         "formula; they drive the simulations and the certificates. Rows marked *reading* reproduce a printed "
         "value by contradicting a stated formula: they are shown with the conflict and never used for "
         "T_i, Delta_i, rho_bar_i or lambda_bar_i (docs/paper-notes.md).", "",
         "| protocol | network | constant | formula | computed | paper | match | used | conflict |",
         "|---|---|---|---|---|---|---|---|---|"]
    for r in consts:
        L.append(f"| {r['protocol']} | {r['network']} | {r['name']} | {r['formula']} | {_f(r['computed'], '.5g')} | "
                 f"{_f(r['paper'], '.6g')} | {'-' if r['match'] is None else ('yes' if r['match'] else 'no')} | "
                 f"{'yes' if r['used'] else 'no'} | {_md(r['conflict'] or '')} |")
    others = [rd for rd in designed["readings"] if rd != CONSTANTS_READING]
    L += ["", f"MASP and MAD from eq (28)-(29) with the printed phi_ib(0) (`masp_mad.json`). The constants, and so "
          f"the certificate, are those of the {CONSTANTS_READING} W; the other readings' columns say whether "
          "Theorem 1 certifies anything under them:", "",
          f"| protocol | network | phi(0) | T_i (nqcs, {CONSTANTS_READING}) | Delta_i (nqcs, {CONSTANTS_READING}) | "
          + "".join(f"T_i, Delta_i under {rd} | " for rd in others)
          + "T_i (paper) | Delta_i (paper) | why not certified | best T_i over admissible phi(0) |",
          "|---|---|---|---|---|" + "---|" * len(others) + "---|---|---|---|"]
    for e in mm:
        comp = e["computed"]
        why = e["input_error"] if not e["valid_input"] else (comp["reason"] or "")
        alt = "".join(f"{_md(b['reason'] or '')} | " if not b["certified"] else f"{_f(b['T'])}, {_f(b['Delta'])} | "
                      for b in (e["by_reading"][rd] for rd in others))
        L.append(f"| {e['protocol']} | {e['network']} | {e['paper']['phi_0']} | "
                 f"{_f(comp and comp['T'])} | {_f(comp and comp['Delta'])} | {alt}{e['paper']['T']} | "
                 f"{e['paper']['Delta']} | {_md(why)} | {_f(e['optimized_phi0']['T_at_Delta_0'])} |")
    for e in mm:
        if e["optimized_phi0"]["reason"]:
            L.append("")
            L.append(f"* {e['protocol']}, {e['network']}: {e['optimized_phi0']['reason']}.")
    for rd in others:
        lw = designed["readings"][rd]
        if not lw["admissible"]:
            L += ["", f"* W reading {rd}: {lw['reason']}: {lw['detail']}. Its runs use the same ETM gains "
                  "(gamma_i0, rho_i, lambda_bar_i) as the example-text runs, but no T_i or Delta_i is certified for "
                  "it, no simulation is run at certified bounds for it, and no conservatism ratio is given for it."]
    L += ["", "### The paper's printed bounds against the certificate", "",
          "Under the consistent readings, the printed T_i and Delta_i of Section V are compared with the largest "
          "certified values: with the printed phi(0), and with the best admissible phi(0) (the trade-off curve). "
          "A ratio above 1 means the printed bound is *not* certified by Theorem 1 with the paper's own "
          "formulas.", "",
          "| protocol | network | T_i (paper) | T_i certified, printed phi(0) | T_i certified, best phi(0) | "
          "printed / best | Delta_i (paper) | Delta_i certified, best phi(0) | printed / best |",
          "|---|---|---|---|---|---|---|---|---|"]
    for e in mm:
        g, o, comp = e["gap"], e["optimized_phi0"], e["computed"]
        L.append(f"| {e['protocol']} | {e['network']} | {e['paper']['T']} | {_f(comp and comp['T'])} | "
                 f"{_f(o['T_at_Delta_0'])} | {_f(g['T_printed_over_best'], '.3g')} | {e['paper']['Delta']} | "
                 f"{_f(o['Delta_max'])} | {_f(g['Delta_printed_over_best'], '.3g')} |")
    unreached = [e for e in mm if e["gap"]["T_printed_over_best"] is None or e["gap"]["T_printed_over_best"] > 1]
    if unreached:
        L += ["", "The printed MASP cannot be reached under any consistent reading for: " + ", ".join(
            f"{e['protocol']} {e['network']} (" + ("no certified T_i at all" if e["gap"]["T_printed_over_best"] is None
                                                   else f"printed {e['gap']['T_printed_over_best']:.3g} x the best "
                                                        "certified T_i") + ")" for e in unreached) + "."]
    L += ["", "![MASP-MAD trade-off](tradeoff.png)", "",
          "The trade-off: eq (29a) bounds T_i and (29b) bounds Delta_i once phi_i0(0), phi_i1(0) are chosen; "
          "the curve is the largest certified T_i for each Delta_i over a grid of admissible choices "
          "(`tradeoff.json`).", "",
          "### Checked by simulation", ""]
    for (proto, rd), cs in by_proto.items():
        L.append(f"At the certified bounds of {PROTOCOLS.get(proto, proto)} (T = {[round(t, 5) for t in cs[0]['T']]}, "
                 f"Delta = {[round(d, 5) for d in cs[0]['Delta']]}), W reading {rd}:")
        L.append("")
        L.append("| timing | seed | status | max abs(eta) | max abs(eta), last 5 s | transmissions / samples | "
                 "warnings |")
        L.append("|---|---|---|---|---|---|---|")
        for c in cs:
            L.append(f"| {c['timing']} | {c['seed']} | {c['status']} | {c['max_tracking_error']:.4g} | "
                     f"{c['max_tracking_error_last_window']:.4g} | {c['transmissions']} / {c['samples']} | "
                     f"{', '.join(c.get('warnings', [])) or '-'} |")
        ok = all(c["status"] == "success" and c["max_tracking_error_last_window"] <= opts.track_tol for c in cs)
        L.append("")
        L.append(f"Still tracks (max abs(eta) over the last 5 s at most {opts.track_tol:g}, the criterion of the claims "
                 f"and of the empirical MASP) in every run: **{'yes' if ok else 'no'}**.")
        if not ok:
            L.append("Theorem 1 promises ISS from (e_r, e_f) only; a W that does not see an error that drives the "
                     "tracking error (the example-text W has no e_f term while u_f travels over the network) lets "
                     "that error grow inside the certified bounds (docs/paper-notes.md items 25 and 35).")
        L.append("")
    for rd, r in uncert.items():
        L.append(f"W reading {rd}: {r}: no certified bounds to simulate.")
        L.append("")
    if not by_proto:
        L.append("No protocol has a certified pair, so there is nothing to simulate at certified bounds.")
        L.append("")
    hz = next(iter(emp.values()))["horizon"] if emp else None
    L += [f"Empirical MASP: bisection on a common factor of T_i (constant timing) for the largest loop that still "
          f"tracks (max abs(eta) over the last 5 s at most {opts.track_tol}), each run over {_f(hz)} time units "
          "(shorter than the cases' horizons, so its values differ slightly from Table 1's):", "",
          "| protocol | W reading | certified T_i under this W | base T_i | Delta_i | empirical T_i | "
          "empirical / base | note |",
          "|---|---|---|---|---|---|---|---|"]
    for (proto, rd), e in emp.items():
        kind = _empirical_base(designed, proto, rd)[2]
        cert = _certified(designed, proto, rd)
        note = {"certified": "base = certified T_i" + (": the ratio is the theorem's conservatism"
                                                        if e["scale"] is not None else ""),
                "other": f"base = the {CONSTANTS_READING} certificate's T_i, the search's starting point only: "
                         "no conservatism ratio",
                "case": "no certified T_i: base = the case's T_i"}[kind]
        if e["reason"]:
            note = f"{e['reason']}; {note}"
        dl = e["Delta"] if not isinstance(e["Delta"], (list, tuple)) else [round(d, 5) for d in e["Delta"]]
        cert_cell = uncert.get(rd) or ("-" if cert is None else str([round(t, 5) for t in cert[0]]))
        L.append(f"| {proto} | {rd} | {_md(cert_cell)} | {[round(t, 5) for t in e['T_base']]} | {dl} | "
                 f"{'-' if e['T'] is None else [round(t, 5) for t in e['T']]} | "
                 f"{'-' if kind == 'other' else _f(e['scale'], '.3g')} | {_md(note)} |")
    L += ["", "![empirical MASP](empirical_masp.png)", ""]
    return "\n".join(L)
