"""``kind = "masp"`` studies: the empirical largest ``T_i`` at every point, beside Theorem 1's certified one.

:func:`bisect_point` applies the criterion of :func:`nqcs.design.checks.empirical_masp` (the same
bisection, :func:`nqcs.design.checks.largest_scale`, and the same "still tracks" test,
:func:`nqcs.design.checks.tracking_metric`) to any scenario: the sampling bounds of the chosen
networks are scaled together, ``T_i = s T_i(point)``, and ``s`` is bisected in ``[1, s_hi]``.
With a ``Delta_i`` axis, the rows draw the empirical MASP-MAD curve.

:func:`certified_curves` gives Theorem 1's certified MASP-MAD curve (:func:`nqcs.design.tradeoff`)
for the same networks where nqcs knows the constants of Assumptions 5-7: the paper's robot
arms with their ETM (``trigger.kind = "robot-arms-etm"``).
"""
from __future__ import annotations

import json

__all__ = ["bisect_point", "certified_curves", "scaled"]


def scaled(doc: dict, indices, s: float) -> dict:
    """``doc`` with the sampling bounds of networks ``indices`` multiplied by ``s`` (delays unchanged)."""
    from .spec import assign

    for i in indices:
        t = doc["networks"][i]["timing"]
        for k in ("interval_max", "interval", "interval_min"):
            if t.get(k) is not None:
                doc = assign(doc, ("networks", i, "timing", k), float(t[k]) * s)
    return doc


def bisect_point(ctx, doc, ss) -> dict:
    """One bisection at a point; the row's ``masp_*`` columns (see docs/studies.md)."""
    from ..design.checks import largest_scale, tracking_metric
    from ..scenario import parse_scenario_doc
    from ..simulate import simulate

    m = ctx["masp"]
    nets = doc["networks"]
    names = [n["name"] for n in nets]
    idx = [i for i, n in enumerate(names) if m["networks"] is None or n in m["networks"]]
    evals = []

    def tracks(s):
        sc, system = parse_scenario_doc(scaled(doc, idx, s), "scenario", base_dir=ctx["base_dir"])
        sim = sc.simulation
        res = simulate(system, sim.horizon, xp0=sc.initial.xp0, xr0=sc.initial.xr0, xc0=sc.initial.xc0,
                       seed=ss, method=sim.method, max_step=sim.max_step, rtol=sim.rtol, atol=sim.atol,
                       max_norm=sim.max_norm, engine=sim.engine, store="full")
        metric = tracking_metric(res, m["window"])
        evals.append([float(s), metric, res.status])
        return metric <= m["track_tol"]

    found = largest_scale(tracks, s_hi=m["s_hi"], rel_tol=m["rel_tol"], max_iter=m["max_iter"],
                          track_tol=m["track_tol"])
    s = found["scale"]
    # no scale: the loop does not track even at the point's own T_i, so there is no MASP to report; a status of
    # its own, so that these rows are not counted (or drawn) as found
    out = {"status": "success" if s is not None else "not-tracking", "message": found["reason"] or "", "masp_scale": s,
           "masp_evaluations": len(evals), "masp_points": json.dumps(evals), "engine": None, "warnings": ""}
    for i in idx:
        t = nets[i]["timing"]
        out[f"masp_T_base[{names[i]}]"] = float(t["interval_max"])
        out[f"masp_T[{names[i]}]"] = None if s is None else float(t["interval_max"]) * s
        out[f"masp_Delta[{names[i]}]"] = float(t.get("delay_max", 0.0))
    return out


def certified_curves(resolved: dict) -> dict:
    """Theorem 1's certified MASP-MAD curve per network of a resolved scenario, or why there is none.

    Returns ``{"curves": {network: {"Delta": [...], "T": [...]}}, "reason": str | None}``. Known
    constants: the robot arms with ``robot-arms-etm`` triggers (:func:`nqcs.examples.robot_arms.theorem1_inputs`,
    as ``nqcs reproduce`` computes them); for any other system the reason says so.
    """
    from ..design.report import _net_design
    from ..examples import robot_arms as ra
    from ..scenario import Scenario, _arm_of

    sc = Scenario.model_validate(resolved)
    if sc.system.kind != "robot-arms":
        return {"curves": {}, "reason": f"nqcs knows Theorem 1's constants for the robot arms only (system.kind = "
                                        f"{sc.system.kind!r}); `nqcs design` computes a curve from your constants"}
    curves, why = {}, []
    params = ra.Params(a=tuple(sc.system.a), c=tuple(sc.system.c), b=tuple(map(tuple, sc.system.b)),
                       uf_amplitude=sc.system.uf_amplitude, uf_frequency=sc.system.uf_frequency)
    for i, n in enumerate(sc.networks):
        if n.trigger.kind != "robot-arms-etm":
            why.append(f"network {n.name!r}: trigger.kind = {n.trigger.kind!r}, not 'robot-arms-etm'")
            continue
        proto = "tod" if n.protocol in ("tod", "try-once-discard") else "rr"
        arm = _arm_of(i, n)
        kw = ra.theorem1_inputs(proto, n.trigger.rho_fraction, params, w_omega=n.trigger.omega)[arm]
        entry = _net_design(kw, ra.PRINTED[ra._proto(proto)], arm)
        tr = entry["tradeoff"]
        pts = [(d, t) for d, t in zip(tr["Delta"], tr["T"]) if t is not None]
        if pts:
            curves[n.name] = {"Delta": [p[0] for p in pts], "T": [p[1] for p in pts], "protocol": proto}
        else:
            why.append(f"network {n.name!r} ({proto}): {tr.get('reason') or 'no certified pair'}")
    return {"curves": curves, "reason": "; ".join(why) or None}
