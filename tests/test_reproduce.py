"""The main job's tables, headline and figures, built from synthetic results (no simulation)."""
import pytest

from nqcs import reproduce as rp


def _row(cid, tx, final, max5, samples=2300):
    return {"id": cid, "status": "success", "horizon": 23.0,
            "networks": [{"name": f"arm{i + 1}", "samples": samples, "transmissions": t,
                          "final_tracking_error": f, "max_tracking_error_last_5s": m}
                         for i, (t, f, m) in enumerate(zip(tx, final, max5))]}


def _rows(event_tx, event_final, event_max, tt_max=(0.17, 0.35)):
    return [_row("rr-event", event_tx, event_final, event_max),
            _row("rr-time", (2300, 2300), (0.0123, 0.0234), tt_max),
            _row("tod-event", event_tx, event_final, event_max, samples=2285),
            _row("tod-time", (2285, 2285), (0.0345, 0.0456), tt_max, samples=2285)]


def _cells(md, case, network):
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [case, network]:
            return cells
    raise AssertionError(f"no row {case} {network} in\n{md}")


def test_table1_markdown_shows_the_final_and_the_largest_error_per_network():
    by = {"example-text": _rows((428, 599), (0.7781, 1.2345), (1.786, 2.304)),
          "eq-33": _rows((2289, 2299), (0.1111, 0.2222), (0.1742, 0.3481))}
    md = rp._md_table(by, {"rr-event": [887, 1448], "tod-event": [1606, 1838], "time": [2000, 2000]})
    head = [c.strip() for c in md.splitlines()[0].strip("|").split("|")]
    for rd in by:
        assert f"final abs(eta_i), {rd}" in head and f"max abs(eta_i) last 5 s, {rd}" in head
    for k, cid in enumerate(rp.CASE_IDS):
        for i in range(2):
            cells = _cells(md, cid, f"arm{i + 1}")
            assert len(cells) == len(head)
            for rd, rows in by.items():
                n = rows[k]["networks"][i]
                assert cells[head.index(f"final abs(eta_i), {rd}")] == f"{n['final_tracking_error']:.4g}"
                assert cells[head.index(f"max abs(eta_i) last 5 s, {rd}")] == \
                    f"{n['max_tracking_error_last_5s']:.4g}"


# -- certificates: only a reading of W with an admissible lambda_i has one ------------------------
def test_eq33_has_no_admissible_lambda_and_example_text_has_sqrt_two_thirds():
    from nqcs.examples import robot_arms as ra

    ex, eq = ra.w_reading_lambda("example-text"), ra.w_reading_lambda("eq-33")
    assert ex["admissible"] and ex["lambda"] == pytest.approx((2 / 3) ** 0.5) and ex["reason"] is None
    assert ex["lambda"] == ra.arm_constants("tod", 0)["lambda"]          # the constants' lambda is this one
    assert not eq["admissible"] and eq["lambda"] == pytest.approx(1.4) and eq["omega"] == 1.0
    assert eq["reason"] == "not certified (no admissible lambda under eq-33, paper-notes 21)"
    with pytest.raises(ValueError, match="w_reading='eq-34'"):
        ra.w_reading_lambda("eq-34")


def _emp(proto, rd, T_base, Delta, scale, reason=None):
    T = None if scale is None else [scale * t for t in T_base]
    pts = [{"T": [t for t in T_base], "max_tracking_error_last_window": 0.1}]
    return {"protocol": proto, "w_reading": rd, "T_base": list(T_base), "Delta": Delta, "track_tol": 1.0,
            "window": 5.0, "horizon": 15.0, "points": pts, "scale": scale, "T": T, "reason": reason}


def test_certificate_and_conservatism_only_under_a_reading_with_admissible_lambda(tmp_path):
    import json

    from nqcs.design import report as dr

    design = dr.compute(0.5)
    tod = [e for e in design["masp_mad"] if e["protocol"] == "try-once-discard"]
    for e in design["masp_mad"]:
        b = e["by_reading"]
        assert not b["eq-33"]["certified"] and b["eq-33"]["T"] is None and b["eq-33"]["Delta"] is None
        assert b["eq-33"]["reason"] == "not certified (no admissible lambda under eq-33, paper-notes 21)"
        assert b["example-text"]["certified"] == bool(e["computed"] and e["computed"]["certified"])
    assert all(e["by_reading"]["example-text"]["T"] == e["computed"]["T"] for e in tod)
    cert_T = tuple(e["computed"]["T"] for e in tod)

    opts = rp.ReproduceOptions()
    plan = dr.check_plan(design, opts, ("example-text", "eq-33"))
    assert {c["w_reading"] for c in plan["checks"]} == {"example-text"}     # no checks at bounds eq-33 lacks
    assert all(c["protocol"] == "tod" for c in plan["checks"])
    # eq-33's empirical MASP is still searched (from the example-text certificate's T_i, a starting point)
    assert plan["empirical"][("try-once-discard", "eq-33")]["T_base"] == cert_T
    assert plan["empirical"][("round-robin", "eq-33")]["T_base"] == (0.01, 0.01)

    emp = {("try-once-discard", "example-text"): _emp("tod", "example-text", cert_T, cert_T, 2.0),
           ("try-once-discard", "eq-33"): _emp("tod", "eq-33", cert_T, cert_T, 9.31),
           ("round-robin", "eq-33"): _emp("rr", "eq-33", (0.01, 0.01), 0.0015, 2.57)}
    md = dr.write(tmp_path, design, [], emp, opts)
    rows = {tuple(c.strip() for c in ln.strip("|").split("|")[:2]): ln for ln in md.splitlines()
            if ln.startswith("| try-once-discard |") or ln.startswith("| round-robin |")}
    eq33 = rows[("try-once-discard", "eq-33")]
    assert "not certified (no admissible lambda under eq-33, paper-notes 21)" in eq33
    assert "9.31" not in eq33 and "the theorem's conservatism" not in eq33
    assert "[0.03157, 0.02317]" in eq33 or str([round(9.31 * t, 5) for t in cert_T]) in eq33   # the value stays
    assert "the theorem's conservatism" in rows[("try-once-discard", "example-text")]
    assert "not certified (no admissible lambda under eq-33" in rows[("round-robin", "eq-33")]
    assert "W reading eq-33: not certified (no admissible lambda under eq-33, paper-notes 21)" in md
    # the MASP table marks eq-33's T_i, Delta_i as not certified on every network
    head = next(ln for ln in md.splitlines() if ln.startswith("| protocol | network | phi(0)"))
    assert "T_i, Delta_i under eq-33" in head
    for e in design["masp_mad"]:
        ln = next(ln for ln in md.splitlines()
                  if ln.startswith(f"| {e['protocol']} | {e['network']} | {e['paper']['phi_0']} | "))
        assert "not certified (no admissible lambda under eq-33, paper-notes 21)" in ln
    mm = json.loads((tmp_path / "masp_mad.json").read_text())
    assert all(m["by_reading"]["eq-33"]["certified"] is False and m["certified_for"] == "example-text" for m in mm)
    doc = json.loads((tmp_path / "design_checks.json").read_text())
    e33 = next(e for e in doc["empirical_masp"] if e["protocol"] == "tod" and e["w_reading"] == "eq-33")
    assert e33["conservatism"] is None and e33["ratio_empirical_over_base"] is None and e33["T"] is not None
    assert e33["certificate"].startswith("not certified")
    ex = next(e for e in doc["empirical_masp"] if e["w_reading"] == "example-text")
    assert ex["conservatism"] == 2.0 and ex["certificate"] is None
    assert [n["w_reading"] for n in doc["not_certified"]] == ["eq-33"]


# -- the opening lines of report.md -------------------------------------------------------------
def test_report_opens_with_savings_and_tracking_of_the_primary_reading_and_who_does_both():
    from nqcs.claims import evaluate_claims

    def rows(ev_tx, ev_max, tt_max, warn=()):
        out = _rows(ev_tx, (0.5, 0.6), ev_max, tt_max)
        for r in out:
            r["trigger"] = r["id"].split("-")[1]
            r["warnings"] = [{"code": w, "network": None, "message": ""} for w in warn] if r["trigger"] == "event" \
                else []
        return out

    by = {"example-text": rows((428, 599), (1.786, 2.304), (0.1739, 0.3482), warn=("tracking-lost",)),
          "eq-33": rows((2300, 2285), (0.1742, 0.3481), (0.1739, 0.3482)),
          "example-text+uf-direct": rows((152, 210), (0.0002122, 0.002589), (1.087e-05, 1.842e-05))}
    claims = [c for rd, cs in by.items() for c in evaluate_claims(cs, [], reading=rd, track_tol=1.0)]
    checks = [{"protocol": "try-once-discard", "w_reading": "example-text", "T": [0.00339, 0.00249],
               "max_tracking_error_last_window": m, "warnings": ["tracking-lost"]} for m in (9.822, 5.24, 13.34)]
    head = "\n".join(rp._headline(by, claims, checks, 1.0))
    first = head.splitlines()[0]
    assert "example-text" in first and "saves transmissions but loses tracking" in first
    assert "`tracking-bounded` fails" in first and "`tracking-lost`" in first
    assert "73.8 to 81.4 % fewer transmissions" in first          # 1 - 599/2285 (TOD) .. 1 - 428/2300 (RR)
    for p, samples in (("Round-Robin", 2300), ("TOD", 2285)):
        line = next(ln for ln in head.splitlines() if ln.startswith(f"* {p}:"))
        assert f"arm1 428 vs {samples}, arm2 599 vs {samples}" in line
        assert "arm1 1.786 vs 0.1739, arm2 2.304 vs 0.3482" in line
    assert "also at Theorem 1's certified bounds (try-once-discard, T = [0.00339, 0.00249]): max |eta| over the " \
           "last 5 s 5.24 to 13.34 in 3 runs (0 within the tolerance, `tracking-lost` in 3)" in head
    both = next(ln for ln in head.splitlines() if "both saves and tracks" in ln)
    assert both.startswith("* **example-text+uf-direct both saves and tracks** (90.8 to 93.4 % fewer")
    assert "arm1 152 vs 2300" in both and "arm1 0.0002122 vs 1.087e-05" in both
    assert "eq-33: `et-saves` fails, `tracking-bounded` holds" in head

    # a primary reading that saves and tracks says so
    by2 = {"example-text+uf-direct": by["example-text+uf-direct"]}
    claims2 = evaluate_claims(by2["example-text+uf-direct"], [], reading="example-text+uf-direct", track_tol=1.0)
    assert "saves transmissions and keeps tracking" in rp._headline(by2, claims2, [], 1.0)[0]


# -- rho_sweep.png: a reading on the time-triggered level stays visible -----------------------------
def test_sweep_figure_sets_readings_on_the_time_triggered_level_apart():
    import matplotlib.pyplot as plt

    fracs = (0.1, 0.5, 0.9)
    sweep = []
    for p in ("rr", "tod"):
        for rd in rp.VARIANTS:
            for k, f in enumerate(fracs):
                on = rd.startswith("eq-33") and p == "rr"        # eq-33 sends (almost) every sample on RR only
                tx = (2300 - k, 2299 - k) if on else (1500 - 500 * k, 1600 - 500 * k)
                sweep.append({"protocol": p, "reading": rd, "rho_fraction": f,
                              "networks": [{"name": f"arm{i + 1}", "samples": 2300, "transmissions": t,
                                            "max_tracking_error_last_5s": 0.1} for i, t in enumerate(tx)]})
    fig = rp._sweep_fig(sweep)
    try:
        rr, tod = fig.axes[0], fig.axes[1]
        styles = {}
        for ln in rr.lines:
            if ", arm" in str(ln.get_label()):
                rd = ln.get_label().split(", arm")[0]
                styles.setdefault(rd, set()).add((ln.get_color(), ln.get_marker()))
        assert set(styles) == set(rp.VARIANTS)
        assert all(len(v) == 1 for v in styles.values())                 # one style per reading
        assert len({next(iter(v)) for v in styles.values()}) == len(rp.VARIANTS)
        assert len({next(iter(v))[1] for v in styles.values()}) == len(rp.VARIANTS)   # and one marker each
        # the RR panel zooms onto the level: the eq-33 readings' lines, in % of the samples, apart from 100 %
        insets = [a for a in rr.child_axes if a.get_title().startswith("zoom")]
        assert len(insets) == 1
        ins = insets[0]
        assert {ln.get_label().split(", arm")[0] for ln in ins.lines if ", arm" in str(ln.get_label())} == {
            "eq-33", "eq-33+uf-direct"}
        lo, hi = ins.get_ylim()
        assert lo < 100 * (2297 / 2300) and hi > 100 and hi - lo < 1.0
        assert not tod.child_axes                                          # no zoom where no reading is there
    finally:
        plt.close(fig)
