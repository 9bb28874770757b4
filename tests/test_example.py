"""The paper's example (Section V) and the main job ``nqcs reproduce``."""
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import nqcs
from nqcs.cli import app
from nqcs.examples import robot_arms as ra


def test_controller_gives_the_papers_F_eta_without_network_errors():
    p = ra.Params().as_dict()
    rng = np.random.default_rng(0)
    for _ in range(20):
        xp, xr, t = rng.normal(size=4), rng.normal(size=4), rng.uniform(0, 10)
        uf = ra.feedforward_output(t, None, xr, p)
        uc = ra.controller_output(t, None, np.concatenate((xp, xr)), p)
        deta = ra.arms_dynamics(t, xp, uc + uf, p) - ra.arms_dynamics(t, xr, uf, p)
        eta = xp - xr
        b = p["b"]
        for i in range(2):
            coupling = b[i, 0] * (eta[0] - eta[2]) + b[i, 1] * (eta[1] - eta[3])
            assert deta[2 * i] == pytest.approx(eta[2 * i + 1])
            assert deta[2 * i + 1] == pytest.approx(-eta[2 * i] - eta[2 * i + 1] + coupling)


def test_etm_constants_follow_the_printed_formulas():
    rr = ra.etm_constants("rr")
    tod = ra.etm_constants("tod")
    # computed from the formulas; compared with the printed values
    assert [round(k["D"], 4) for k in tod] == [5.1303, 6.9282]          # printed L_i0 (TOD) = D_i
    assert [round(k["M"] * k["D"], 4) for k in rr] == [8.886, 12.0]      # printed L_i0 (RR) = M_i D_i
    assert [round(k["L1"], 4) for k in rr] == [18.8501, 25.4558]         # printed L_i1 (RR)
    # gamma_i0 = sqrt(pi + varrho_i0 D_i^2) as printed -- not the printed value 22.9436 of another reading
    for k in rr + tod:
        assert k["gamma0"] == pytest.approx(math.sqrt(0.005 + 0.05 * k["D"] ** 2))
        assert k["lambda"] == pytest.approx(math.sqrt(2 / 3))           # the floor of the lambda formula, both
        assert k["L1"] == pytest.approx(k["M"] ** 2 * k["D"] / k["lambda"])
    assert [round(k["rho_bar"], 4) for k in rr] == [0.0501, 0.0371]
    for k in rr + tod:
        assert 0 < k["rho"] < k["rho_bar"] and k["lambda"] <= k["lambda_bar"] < 1
    with pytest.raises(ValueError, match=r"rho_fraction=1.5 must lie in \[0, 1\)"):
        ra.etm_constants("rr", 1.5)
    with pytest.raises(ValueError, match="protocol='csma'"):
        ra.etm_constants("csma")


def test_constants_table_marks_every_conflicting_reading_unused():
    for p in ("rr", "tod"):
        rows = ra.constants_table(p)
        used = [r for r in rows if r["used"]]
        assert all(r["conflict"] is None for r in used)
        assert all(r["conflict"] for r in rows if not r["used"])
        # exactly one used row per constant and network: the set that the certificate reads
        keys = [(r["network"], r["name"]) for r in used]
        assert len(keys) == len(set(keys))
        # the readings that reproduce the printed gamma values are there, unused
        g = [r for r in rows if r["name"] == "gamma_i0" and not r["used"]]
        assert len(g) == 2 and all(r["match"] for r in g)
        for kw in ra.theorem1_inputs(p):
            v = {r["name"]: r["computed"] for r in used if r["network"] == kw["name"]}
            assert (kw["gamma0"], kw["gamma1"], kw["lam"], kw["L1"]) == (v["gamma_i0"], v["gamma_i1"],
                                                                          v["lambda_i"], v["L_i1"])
    tod = ra.constants_table("tod")
    lam_alt = [r for r in tod if r["name"] == "lambda_i" and not r["used"]]
    assert [round(r["computed"], 4) for r in lam_alt] == [0.4714, 0.4714] and "below sqrt" in lam_alt[0]["conflict"]
    l1_alt = [r for r in tod if r["name"] == "L_i1" and not r["used"]]
    assert all(r["match"] for r in l1_alt)                      # sqrt(ell) D / lambda gives the printed TOD L_i1


def test_example_structure_three_nodes_per_arm():
    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015)
    assert [len(n.nodes) for n in sysm.networks] == [3, 3]
    assert sysm.layouts[0].signals == ("yp[0]", "yr[0]", "yp[1]", "yr[1]", "uc[0]", "uf[0]")
    direct = ra.build("rr", "event", T=0.01, Delta=0.0015, uf_over_network=False)
    assert direct.layouts[1].signals[-1] == "uc[1]"
    with pytest.raises(ValueError, match="trigger of network arm2='sometimes'"):
        ra.build("rr", triggers=("time", "sometimes"), T=0.01, Delta=0.0)


def test_time_triggered_arms_track_with_direct_feedforward():
    sysm = ra.build("rr", "time", T=0.01, Delta=0.0015, uf_over_network=False)
    res = nqcs.simulate(sysm, 10.0, xp0=ra.XP0, xr0=ra.XR0, max_step=2e-3)
    eta = res.tracking_error_norm()
    assert res.success and eta[-1] < 1e-2 * eta[0]


def test_reproduce_cli_writes_every_artifact(tmp_path):
    out = tmp_path / "rep"
    r = CliRunner().invoke(app, ["reproduce", "--out", str(out), "--horizon-scale", "0.05", "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert r.output.count("[") >= 4 and "rr-event" in r.output and "tod-time" in r.output
    for f in ("fig1_rr.png", "fig2_tod.png", "table1.json", "table1.md", "report.md", "run.json",
              "rho_sweep.json", "rho_sweep.png", "claims.json", "results/rr-event.npz", "results/eq-33-rr-event.npz"):
        assert (out / f).is_file(), f
    assert (out / "fig1_rr.png").stat().st_size > 20_000
    table = json.loads((out / "table1.json").read_text())
    assert set(table) == {"reading", "cases", "paper", "alternatives"}
    assert table["reading"] == "example-text"
    assert [a["reading"] for a in table["alternatives"]] == ["eq-33", "example-text+uf-direct", "eq-33+uf-direct"]
    assert table["paper"] == {"rr-event": [887, 1448], "tod-event": [1606, 1838], "time": [2000, 2000]}
    for cases in [table["cases"]] + [a["cases"] for a in table["alternatives"]]:
        assert [c["id"] for c in cases] == ["rr-event", "rr-time", "tod-event", "tod-time"]
        for c in cases:
            assert {"id", "protocol", "trigger", "horizon", "networks", "final_tracking_error",
                    "max_tracking_error_last_5s", "status", "warnings"} <= set(c)
            for n in c["networks"]:
                assert set(n) == {"name", "T", "Delta", "samples", "transmissions", "final_tracking_error",
                                  "max_tracking_error_last_5s"}
                assert 0 < n["transmissions"] <= n["samples"]
                assert n["samples"] == round(c["horizon"] / n["T"])
            # per network: each arm's own error, never above the whole system's
            assert all(n["max_tracking_error_last_5s"] <= c["max_tracking_error_last_5s"] + 1e-12
                       for n in c["networks"])
    saved = nqcs.load(out / "results" / "rr-event.npz")
    assert saved.transmissions.tolist() == [n["transmissions"] for n in table["cases"][0]["networks"]]
    assert table["cases"][0]["networks"][1]["final_tracking_error"] == pytest.approx(
        float(np.linalg.norm(saved.eta[-1, 2:])))
    report = (out / "report.md").read_text()
    md = (out / "table1.md").read_text()
    # the opening lines: the primary reading's transmissions and tracking, ET vs TT, from this run
    opening = report.split("\n## ")[0]
    assert "**In short: the primary reading, example-text" in opening.splitlines()[2]
    cs = {c["id"]: c for c in table["cases"]}
    for p in ("rr", "tod"):
        for ne, nt in zip(cs[f"{p}-event"]["networks"], cs[f"{p}-time"]["networks"]):
            assert f"{ne['name']} {ne['transmissions']} vs {nt['transmissions']}" in opening
            assert f"{ne['name']} {ne['max_tracking_error_last_5s']:.4g} vs {nt['max_tracking_error_last_5s']:.4g}" \
                in opening
    for doc in (md, report):       # the markdown Table 1 shows each network's final |eta_i| from the results
        assert "final abs(eta_i), example-text" in doc
        for c in table["cases"]:
            for n in c["networks"]:
                assert any(ln.startswith(f"| {c['id']} | {n['name']} |") and
                           f"| {n['final_tracking_error']:.4g} |" in ln for ln in doc.splitlines())
    assert "fig1_rr.png" in report and "Deviations" in report and "887" in report
    assert "## Claims" in report and "rho_sweep.png" in report and "## Diagnostics" in report
    assert "## Theorem 1" in report and "tradeoff.png" in report and "Empirical MASP" in report
    claims = json.loads((out / "claims.json").read_text())
    assert {(c["claim"], c["reading"]) for c in claims} == {
        (k, rd) for k in ("et-saves", "rr-below-tod", "net1-below-net2", "tracking-bounded",
                          "savings-grow-with-rho") for rd in ("example-text", "eq-33", "example-text+uf-direct",
                                                              "eq-33+uf-direct")}
    assert all(isinstance(c["holds"], bool) and c["evidence"] for c in claims)
    sweep = json.loads((out / "rho_sweep.json").read_text())
    assert sweep["rho_fractions"][0] == 0.05 and sweep["rho_fractions"][-1] == 0.99
    assert len(sweep["runs"]) == 2 * 4 * len(sweep["rho_fractions"])
    consts = json.loads((out / "constants.json").read_text())
    assert all(set(r) == {"protocol", "network", "name", "formula", "computed", "paper", "match", "used",
                          "conflict"} for r in consts)
    assert any(r["match"] is False and r["used"] for r in consts)   # printed values the formulas do not give
    mm = json.loads((out / "masp_mad.json").read_text())
    by = {(m["protocol"], m["network"]): m for m in mm}
    tod1 = by[("try-once-discard", "arm1")]
    assert tod1["computed"]["certified"] and tod1["inputs"]["lam"] == pytest.approx(math.sqrt(2 / 3))
    assert tod1["paper"] == {"T": 0.0279, "Delta": 0.00445, "phi_0": 1.0468}
    assert tod1["gap"]["T_printed_over_certified"] == pytest.approx(0.0279 / tod1["computed"]["T"])
    assert not by[("round-robin", "arm2")]["valid_input"] and "phi0_0=0.8816" in by[("round-robin", "arm2")][
        "input_error"]
    checks = json.loads((out / "design_checks.json").read_text())
    # only the example-text W has an admissible lambda_i, so only it is checked at certified bounds
    assert [(c["protocol"], c["w_reading"], len(c["runs"])) for c in checks["checks"]] == [
        ("try-once-discard", "example-text", 4)]
    assert [n["w_reading"] for n in checks["not_certified"]] == ["eq-33"]
    assert all(m["by_reading"]["eq-33"]["certified"] is False for m in mm)
    for emp in checks["empirical_masp"]:
        assert emp["scale"] is None or emp["scale"] >= 1.0
    for f in ("tradeoff.png", "empirical_masp.png", "tradeoff.json"):
        assert (out / f).is_file()


def test_cli_rejects_bad_options_with_exit_code_2(tmp_path):
    r = CliRunner().invoke(app, ["reproduce", "--out", str(tmp_path), "--rho-fraction", "2"])
    assert r.exit_code == 2 and "--rho-fraction=2.0" in r.output
    assert CliRunner().invoke(app, ["version"]).output.strip() == nqcs.__version__
    assert "nqcs reproduce --out" in CliRunner().invoke(app, ["reproduce", "--help"]).output


def test_reproduce_reports_progress_over_every_run(tmp_path):
    from nqcs.reproduce import ReproduceOptions, reproduce

    seen = []
    reproduce(tmp_path, ReproduceOptions(horizon_scale=0.02, workers=1, rho_sweep=(0.5,), check_seeds=(0,),
                                         variants=("example-text",), save_results=False),
              echo=lambda msg: None, progress=lambda done, total: seen.append((done, total)))
    totals = {t for _, t in seen}
    assert len(totals) == 1 and seen[-1][0] == seen[-1][1] == totals.pop()
    assert [d for d, _ in seen] == list(range(1, len(seen) + 1))         # one step per run, in order
