"""Run diagnostics (nqcs.diagnostics): every code on a model built to trigger it and on one that must not.

The models are 2-state linear loops (``x' = A x + B u``, ``y = x``) tracking a copy of the
plant; horizons of a few seconds keep every test well under a second once compiled.
"""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

import nqcs
from nqcs.cli import app
from nqcs.diagnostics import WARNING_CODES, diagnose
from helpers import ErrorThreshold

STABLE = [[0.0, 1.0], [-2.0, -1.0]]
UNSTABLE = [[0.0, 1.0], [2.0, 0.0]]
PD = [[-1.0, -1.0, 1.0, 1.0]]                       # u_c = -(y^_p - y^_r)
ETM = nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5)


def loop(nodes, trigger="time", *, A=STABLE, K=PD, actuator_net=False):
    """One network 'bus' with ``nodes`` and ``trigger``; with ``actuator_net`` u_c travels over a second one."""
    plant = nqcs.System.linear(A, [[0.0], [1.0]], np.eye(2))
    nets = [nqcs.Network("bus", nodes=nodes, T=0.05, Delta=0.01, trigger=trigger)]
    if actuator_net:
        nets.append(nqcs.Network("act", nodes=[nqcs.Node("u", ["uc"])], T=0.05, Delta=0.01))
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain(K), networks=nets)


def pairs(quantizer=None, zoom=None):
    """Nodes (yp[0], yr[0]) quantized as given, (yp[1], yr[1]) and u_c."""
    return [nqcs.Node("p", ["yp[0]", "yr[0]"], quantizer, zoom or nqcs.Zoom()),
            nqcs.Node("v", ["yp[1]", "yr[1]"]), nqcs.Node("u", ["uc"])]


def run(system, t_final=2.0, **kw):
    kw.setdefault("engine", "fast")
    return nqcs.simulate(system, t_final, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1, **kw)


def codes(res):
    return [(w["code"], w["network"]) for w in res.warnings]


def only(res, code):
    ws = [w for w in res.warnings if w["code"] == code]
    assert len(ws) == 1, res.warnings
    return ws[0]["message"]


# -- etm-inert -------------------------------------------------------------------------------
def test_etm_inert_when_the_network_carries_no_output_pair():
    res = run(loop([nqcs.Node("y", ["yp"])], ETM, actuator_net=True))    # y_p without y_r: phi_i = 0
    assert res.success and res.transmissions[0] == res.samples[0] > 0
    assert codes(res) == [("etm-inert", "bus")]
    msg = only(res, "etm-inert")
    assert "network 'bus'" in msg and f"every one of its {res.samples[0]} sampling instants" in msg
    assert "no pair of plant and reference outputs" in msg and "time-triggered in effect" in msg


@pytest.mark.parametrize("W, zoom, floor", [
    (nqcs.NormW(("eta", "r", "mu")), nqcs.Zoom(mu0=1.0, omega=1.0), "Omega = 1, mu0 = 1"),
    (nqcs.WeightedW(1.0, ("eta",)), nqcs.Zoom(mu0=1.0, omega=0.5, mu_min=1.0), "floor mu_min = 1"),
])
def test_etm_inert_when_w_holds_mu_and_mu_never_shrinks(W, zoom, floor):
    trig = nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=W)
    res = run(loop(pairs(nqcs.UniformQuantizer(0.01), zoom), trig))
    assert codes(res) == [("etm-inert", "bus")]
    msg = only(res, "etm-inert")
    # gamma |mu|^2 >= 1, rho lambda_bar = 0.25: a skip needs |eta_i| > sqrt(1 / 0.25) = 2 > |eta(0)| = 1
    assert "W_i contains |mu_i|" in msg and floor in msg and "|eta_i| > 2" in msg and "smallest Gamma_i" in msg


def test_etm_inert_with_a_tiny_threshold_ratio():
    trig = nqcs.PaperETM(gamma=1.0, rho=1e-6, lambda_bar=0.5, W=nqcs.NormW(("eta",)))
    res = run(loop(pairs(), trig))
    assert codes(res) == [("etm-inert", "bus")]
    msg = only(res, "etm-inert")
    assert "(rho lambda_bar / gamma) phi_i = 5e-07 phi_i" in msg and "never fell below" in msg


@pytest.mark.parametrize("trigger, zoom", [
    (ETM, None),                                                        # skips: not inert
    (ETM, nqcs.Zoom(mu0=0.1, omega=0.9)),                               # mu in W, but mu shrinks
    (nqcs.PaperETM(gamma=1.0, rho=0.0, lambda_bar=0.5), None),          # rho = 0: time-triggered by design
    ("time", None),
])
def test_no_etm_inert_warning(trigger, zoom):
    res = run(loop(pairs(nqcs.UniformQuantizer(0.01) if zoom else None, zoom), trigger))
    assert res.success and res.warnings == []
    if trigger is ETM:
        assert res.transmissions[0] < res.samples[0]


# -- no-transmissions ------------------------------------------------------------------------
def test_no_transmissions_says_how_many_samples_and_that_the_error_grew():
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], ErrorThreshold(1e6), A=UNSTABLE, actuator_net=True),
              engine="reference")
    assert res.success and res.transmissions[0] == 0 and res.transmissions[1] == res.samples[1]
    assert ("no-transmissions", "bus") in codes(res) and all(n == "bus" or n is None for _, n in codes(res))
    msg = only(res, "no-transmissions")
    e = res.tracking_error_norm()
    assert f"none of its {res.samples[0]} sampling instants" in msg
    assert f"grew from |eta(0, 0)| = {e[0]:.4g} to {e[-1]:.4g}" in msg


def test_no_transmissions_without_growth_says_only_the_count():
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], ErrorThreshold(1e6), actuator_net=True), engine="reference")
    e = res.tracking_error_norm()
    assert e[-1] < e[0] and "grew" not in only(res, "no-transmissions")


def test_a_network_that_transmits_has_no_such_warning():
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], ErrorThreshold(1e-12), actuator_net=True), engine="reference")
    assert res.transmissions[0] > 0 and "no-transmissions" not in [c for c, _ in codes(res)]


# -- saturations -----------------------------------------------------------------------------
def test_saturations_counted_per_node_with_the_first_time():
    res = run(loop(pairs(nqcs.UniformQuantizer(0.01, 0.05), nqcs.Zoom(mu0=1.0, omega=0.9))))
    assert codes(res) == [("saturations", "bus")]
    n = res.saturations("bus")
    msg = only(res, "saturations")
    first = res.event_t[(res.event_kind == 0) & res.event_saturated][0]
    assert n[0] > 0 and n[1:].sum() == 0
    assert f"at {n.sum()} of {res.samples[0]} sampling instants" in msg and f"'p' {n[0]}" in msg
    assert f"first at t = {first:.4g}" in msg and "'v'" not in msg


def test_no_saturation_warning_with_an_unbounded_range():
    res = run(loop(pairs(nqcs.UniformQuantizer(0.01), nqcs.Zoom(mu0=1.0, omega=0.9))))
    assert res.saturations("bus").sum() == 0 and res.warnings == []


# -- tracking-lost ---------------------------------------------------------------------------
def test_tracking_lost_gives_the_late_maximum_and_the_initial_error():
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]]))
    assert res.success and codes(res) == [("tracking-lost", None)]
    e = res.tracking_error_norm()
    late = e[res.t >= 1.8].max()
    msg = only(res, "tracking-lost")
    assert f"is {late:.4g}, above its initial value |eta(0, 0)| = {e[0]:.4g}" in msg and "t >= 1.8" in msg


def test_no_tracking_warning_when_the_error_decays_or_is_round_off():
    assert run(loop([nqcs.Node("y", ["yp", "yr"])])).warnings == []
    zero = nqcs.simulate(loop([nqcs.Node("y", ["yp", "yr"])]), 2.0, xp0=[0.3, 0.0], xr0=[0.3, 0.0])
    assert zero.tracking_error_norm().max() <= 1e-9 and zero.warnings == []


def test_tracking_lost_is_not_judged_from_the_end_points_alone():
    # store="events" keeps the first and the last point: fewer than two in the last tenth, no verdict
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]]), store="events")
    assert res.t.size == 2 and res.warnings == []
    res = run(loop([nqcs.Node("y", ["yp", "yr"])], A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]]), store=50)
    assert codes(res) == [("tracking-lost", None)]


# -- plumbing --------------------------------------------------------------------------------
def test_both_engines_give_the_same_warnings():
    trig = nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=nqcs.NormW(("eta", "r", "mu")))
    sysm = loop(pairs(nqcs.UniformQuantizer(0.01, 0.05), nqcs.Zoom(mu0=1.0, omega=1.0)), trig)
    ref, fast = run(sysm, engine="reference"), run(sysm, engine="fast")
    assert fast.meta["engine"] == "fast" and ref.meta["engine"] == "reference"
    assert [c for c, _ in codes(ref)] == ["etm-inert", "saturations"]
    assert ref.warnings == fast.warnings


def test_warnings_are_plain_json_and_survive_save_load(tmp_path):
    system = loop([nqcs.Node("y", ["yp"])], ETM, actuator_net=True)
    res = run(system)
    assert diagnose(system, res) == res.warnings == res.meta["warnings"] != []
    back = nqcs.load(res.save(tmp_path / "r.npz"))
    assert back == res and back.warnings == res.warnings
    s = res.summary()
    assert s["warnings"] == res.warnings and json.loads(json.dumps(s))["warnings"] == res.warnings
    assert {w["code"] for w in res.warnings} <= set(WARNING_CODES)
    res.warnings[0]["code"] = "edited"                                 # a copy: the result is unchanged
    assert res.warnings[0]["code"] == "etm-inert"


def test_batch_rows_carry_the_warning_codes():
    sysm = loop(pairs(nqcs.UniformQuantizer(0.01, 0.05), nqcs.Zoom(mu0=1.0, omega=0.9)))
    df = nqcs.simulate_batch(sysm, 1.0, xp0=[[1.0, 0.0], [0.001, 0.0]], xr0=[0.0, 0.0], workers=1)
    assert list(df["warnings"]) == ["saturations", ""]


SCENARIO = """
name = "inert"
[system]
kind = "custom"
plant = { kind = "linear", A = [[0.0, 1.0], [-2.0, -1.0]], B = [[0.0], [1.0]], C = [[1.0, 0.0], [0.0, 1.0]] }
controller = { kind = "linear", D = [[-1.0, -1.0]] }
[initial]
xp0 = [1.0, 0.0]
xr0 = [0.0, 0.0]
[simulation]
horizon = 1.0
seeds = [0, 1]
[[networks]]
name = "sensors"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }
trigger = { kind = "paper-etm", gamma = 1.0, rho = 0.5, lambda_bar = 0.5 }
nodes = [{ name = "y", signals = ["yp"] }]
[[networks]]
name = "actuators"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }
nodes = [{ name = "u", signals = ["uc"] }]
"""


def test_nqcs_run_prints_and_writes_the_warnings(tmp_path):
    sc = tmp_path / "inert.toml"
    sc.write_text(SCENARIO)
    r = CliRunner().invoke(app, ["run", str(sc), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    flat = " ".join(r.output.split())
    assert "2 warning(s)" in flat and "seed 0, etm-inert" in flat and "seed 1, etm-inert" in flat
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    for run_ in summary["runs"]:
        assert [(w["code"], w["network"]) for w in run_["warnings"]] == [("etm-inert", "sensors")]
    page = (tmp_path / "out" / "report.html").read_text()
    assert page.count("<div class='warn'>") == 2 and "<code>etm-inert</code> (sensors)" in page
    assert "no pair of plant and reference outputs" in page


def test_a_run_starting_on_the_reference_is_judged_against_the_reference_scale():
    """|eta(0,0)| = 0: the small error quantization leaves is not 'lost', a drift of the size of x_r is."""
    from helpers import linear_loop

    sysm = linear_loop(quantizer=nqcs.UniformQuantizer(0.01), zoom=nqcs.Zoom(omega=1.0))   # x_r driven by sin 2t
    small = nqcs.simulate(sysm, 3.0, xp0=[1.0, 0.0], xr0=[1.0, 0.0], engine="reference")
    assert 0 < small.tracking_error_norm().max() < 0.1 * np.linalg.norm(small.x_r, axis=1).max()
    assert "tracking-lost" not in [w["code"] for w in small.warnings]
    drift = nqcs.simulate(loop([nqcs.Node("y", ["yp", "yr"])], A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]]), 2.0,
                          xp0=[1.0, 0.0], xr0=[1.0, 0.0], engine="fast")
    # eta = 0 for ever here (same plant, same input): nothing to report either
    assert drift.tracking_error_norm().max() == 0.0 and drift.warnings == []
    lost = nqcs.simulate(loop([nqcs.Node("y", ["yp", "yr"])], A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]]), 2.0,
                         xp0=[1.2, 0.0], xr0=[1.0, 0.0], engine="fast")
    assert [w["code"] for w in lost.warnings] == ["tracking-lost"] and "of the largest |x_r|" in lost.warnings[0][
        "message"]


def _kernel_counts(monkeypatch, system, t_final, **kw):
    """The (N, 3) counts the engine handed to the diagnostics, and the result."""
    import importlib

    sim_mod = importlib.import_module("nqcs.simulate")
    got = []
    real = sim_mod.diagnose

    def spy(model, res, counts=None):
        got.append(counts)
        return real(model, res, counts)

    monkeypatch.setattr(sim_mod, "diagnose", spy)
    res = run(system, t_final, **kw)
    return got[-1], res


@pytest.mark.parametrize("case", ["saturating", "two-networks-tod", "user-protocol", "diverges"])
@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_the_counts_an_engine_hands_the_diagnostics_are_those_of_its_event_log(monkeypatch, case, engine):
    # the compiled kernel counts samples, transmissions and saturations as it logs them (the log goes cold
    # in the cache before the diagnostics read it); the counts must be the log's, whatever the path
    from nqcs.results import log_counts
    from user_pieces import SampleCycle

    if case == "saturating":
        sysm = loop(pairs(nqcs.UniformQuantizer(0.01, 0.05), nqcs.Zoom(mu0=1.0, omega=1.0)), ETM)
    elif case == "two-networks-tod":
        sysm = loop([nqcs.Node("p", ["yp[0]", "yr[0]"], nqcs.UniformQuantizer(0.05, 3.0), nqcs.Zoom(mu0=0.5)),
                     nqcs.Node("v", ["yp[1]", "yr[1]"])], ETM, actuator_net=True)
        sysm = nqcs.NetworkedSystem(plant=sysm.plant, controller=sysm.controller, networks=[
            nqcs.Network("bus", sysm.networks[0].nodes, T=0.05, Delta=0.01, protocol="tod", trigger=ETM),
            nqcs.Network("act", sysm.networks[1].nodes, T=0.03, Delta=0.005)])
    elif case == "user-protocol":
        sysm = loop(pairs(), ETM)
        sysm = nqcs.NetworkedSystem(plant=sysm.plant, controller=sysm.controller, networks=[
            nqcs.Network("bus", sysm.networks[0].nodes, T=0.05, Delta=0.01, protocol=SampleCycle(), trigger=ETM)])
    else:
        sysm = loop(pairs(nqcs.UniformQuantizer(0.01, 0.05)), A=UNSTABLE, K=[[0.0, 0.0, 0.0, 0.0]])
    counts, res = _kernel_counts(monkeypatch, sysm, engine=engine, max_norm=1e3 if case == "diverges" else 1e8,
                                 t_final=10.0 if case == "diverges" else 2.0)
    assert res.meta["engine"] == engine
    want = log_counts(res.event_network, res.event_kind, res.event_transmitted, res.event_saturated,
                      len(res.network_names))
    np.testing.assert_array_equal(counts, want)
    assert counts.shape == (len(res.network_names), 3) and counts[:, 0].sum() > 0
    if case == "saturating":
        assert counts[0, 2] > 0                       # the counts are not all zeros by luck
    if case == "diverges":
        assert res.status == "diverged"
    np.testing.assert_array_equal(counts[:, 0], res.samples)
    np.testing.assert_array_equal(counts[:, 1], res.transmissions)
