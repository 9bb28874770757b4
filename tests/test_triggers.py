"""Triggers: the paper's ETM (eq 25), rho = 0 is time-triggered, mixed TT/ET networks."""
import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

import nqcs
from nqcs.design import lambda_bar, rho_bar
from nqcs.examples import robot_arms as ra
from nqcs.triggers import make_trigger
from helpers import e_before_jumps, linear_loop


@given(st.floats(0.1, 50), st.floats(0.0, 0.99), st.integers(0, 2**31))
def test_rho_zero_transmits_at_every_sample(gamma, lam, seed):
    etm = nqcs.PaperETM(gamma=gamma, rho=0.0, lambda_bar=lam)
    sysm = linear_loop(trigger=etm, T=0.05, Delta=0.02, eps=0.01, timing="uniform", amp=2.0)
    res = nqcs.simulate(sysm, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=seed, max_step=0.01)
    assert np.array_equal(res.transmissions, res.samples)
    assert np.all(res.event_gamma[res.event_kind == 0] >= 0)


def test_etm_value_is_eq_25_at_sampling_instants():
    etm = nqcs.PaperETM(gamma=2.0, rho=0.3, lambda_bar=0.5)
    sysm = linear_loop(trigger=etm, T=0.05, Delta=0.01, amp=0.2, zoom=nqcs.Zoom(omega=0.5))
    res = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    lay = sysm.layouts[0]
    eb = e_before_jumps(res)
    for k in np.flatnonzero(res.event_kind == 0):
        row = np.flatnonzero(res.j == res.event_j[k] - 1)[-1]
        e, z = eb[k][lay.global_index], res.z[row][lay.global_index]
        mu = res.mu[row]
        W2 = np.sum(lay.e_eta(e) ** 2) + np.sum(e[lay.channel_index["yr"]] ** 2) + np.sum(mu ** 2)
        eta = lay.eta(z)
        gamma = 2.0 * W2 - 0.3 * 0.5 * float(eta @ eta)
        assert res.event_gamma[k] == pytest.approx(gamma, rel=1e-12, abs=1e-14)
        assert res.event_transmitted[k] == (gamma >= 0)
    assert (~res.event_transmitted[res.event_kind == 0]).any()   # the ETM did skip samples here


def test_skipped_sample_leaves_held_values_unchanged():
    etm = nqcs.PaperETM(gamma=2.0, rho=0.3, lambda_bar=0.5)
    res = nqcs.simulate(linear_loop(trigger=etm, T=0.05, Delta=0.01, amp=0.2, zoom=nqcs.Zoom(omega=0.5)), 1.0,
                        xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert (~res.event_transmitted).any()
    for k in np.flatnonzero((res.event_kind == 1) & ~res.event_transmitted):
        before = np.flatnonzero(res.j == res.event_j[k] - 1)[-1]
        after = np.flatnonzero(res.j == res.event_j[k])[0]
        assert np.array_equal(res.zhat[before], res.zhat[after])


def test_mixed_time_and_event_triggered_networks():
    sysm = ra.build("rr", triggers=("time", "event"), T=0.01, Delta=0.0015, rho_fraction=100.0,
                    allow_uncertified=True)
    assert [n.trigger.name for n in sysm.networks] == ["time", "paper-etm"]
    res = nqcs.simulate(sysm, 5.0, xp0=ra.XP0, xr0=ra.XR0, max_step=2e-3)
    assert res.success
    assert res.transmissions[0] == res.samples[0]              # time-triggered network: every sample
    assert res.transmissions[1] < res.samples[1]                # event-triggered network skips some
    assert res.meta["triggers"] == ["time", "paper-etm"]


def test_design_formulas_eq_26_27():
    assert rho_bar(-30.0, 22.0) == 1.0                          # Lbar <= -gamma
    assert rho_bar(-2.0, 2.5) == 1.0                            # min(1, 1/0.5)
    assert rho_bar(3.0, 7.0) == pytest.approx(0.1)
    assert lambda_bar(0.5, 0.0, 7.0, 3.0) == 0.5
    assert lambda_bar(0.1, 0.09, 7.0, 3.0) == pytest.approx(0.09 * 7 / (1 - 0.27))
    with pytest.raises(ValueError, match=r"rho=0.2 must lie in \[0, rho_bar\)"):
        lambda_bar(0.5, 0.2, 7.0, 3.0)


@pytest.mark.parametrize("kw, match", [
    (dict(gamma=0.0, rho=0.1, lambda_bar=0.5), "gamma=0.0 must be positive"),
    (dict(gamma=1.0, rho=-0.1, lambda_bar=0.5), "rho=-0.1 must be non-negative"),
    (dict(gamma=1.0, rho=0.1, lambda_bar=1.0), r"lambda_bar=1.0 must lie in \[0.0, 1.0\)"),
    (dict(gamma=1.0, rho=0.1, lambda_bar=0.5, W=3), "W must be callable"),
])
def test_etm_validation(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        nqcs.PaperETM(**kw)


def test_trigger_names():
    assert isinstance(make_trigger("time"), nqcs.TimeTriggered)
    with pytest.raises(ValueError, match="needs its constants"):
        make_trigger("event")
    with pytest.raises(ValueError, match="unknown trigger 'sometimes'"):
        make_trigger("sometimes")
    with pytest.raises(ValueError, match="NormW: unknown channel 'x'"):
        nqcs.NormW(("x",))


# -- the example's W as defined in Section V's text: omega |e_a| + |mu| ------------------------
@given(st.floats(0.01, 1.3), st.integers(0, 2**31))
def test_weighted_w_is_omega_norm_of_e_a_plus_norm_of_mu(omega, seed):
    """Against the definition, from the raw arrays: W_i = omega |(e_p - e_r, e_c)| + |mu_i|."""
    rng = np.random.default_rng(seed)
    sysm = linear_loop(quantizer=nqcs.UniformQuantizer(0.3), zoom=nqcs.Zoom(omega=0.6))
    lay = sysm.layouts[0]                 # local entries: yp[0], yr[0], yp[1], yr[1], uc[0], uf[0]
    e, mu = rng.normal(size=len(lay)), rng.uniform(0, 2, size=3)
    w = nqcs.WeightedW(omega)
    e_a = np.array([e[0] - e[1], e[2] - e[3], e[4]])
    assert w(e, mu, None, 0, 0, lay) == pytest.approx(omega * math.sqrt(e_a @ e_a) + math.sqrt(mu @ mu), rel=1e-12)
    w2 = nqcs.WeightedW(omega, ("r", "f"))
    assert w2(e, mu, None, 0, 0, lay) == pytest.approx(omega * math.hypot(e[1], e[3], e[5]) + math.sqrt(mu @ mu))


def test_weighted_w_drives_the_etm_of_eq_25():
    w = nqcs.WeightedW(0.25)
    etm = nqcs.PaperETM(gamma=2.0, rho=0.3, lambda_bar=0.5, W=w)
    sysm = linear_loop(trigger=etm, T=0.05, Delta=0.01, amp=0.2, quantizer=nqcs.UniformQuantizer(0.3),
                       zoom=nqcs.Zoom(omega=0.5))
    res = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine="reference")
    lay = sysm.layouts[0]
    eb = e_before_jumps(res)
    for k in np.flatnonzero(res.event_kind == 0):
        row = np.flatnonzero(res.j == res.event_j[k] - 1)[-1]
        e, z, mu = eb[k][lay.global_index], res.z[row][lay.global_index], res.mu[row]
        e_a = np.concatenate((lay.e_eta(e), e[lay.channel_index["uc"]]))
        W = 0.25 * np.linalg.norm(e_a) + np.linalg.norm(mu)
        eta = lay.eta(z)
        assert res.event_gamma[k] == pytest.approx(2.0 * W * W - 0.15 * float(eta @ eta), rel=1e-12, abs=1e-14)


def test_weighted_w_omega_is_checked_against_the_network():
    """omega_i in (0, (1 - max Omega)/max n): the error names the network, the field and the interval."""
    q = nqcs.UniformQuantizer(0.8)
    etm = nqcs.PaperETM(gamma=1.0, rho=0.1, lambda_bar=0.5, W=nqcs.WeightedW(0.6))
    with pytest.raises(ValueError, match=r"network 'net': trigger.W.omega = 0.6 must lie in "
                                         r"\(0, \(1 - max_j Omega_j\) / max_j n_j\) = \(0, 0.5\)"):
        linear_loop(trigger=etm, quantizer=q, zoom=nqcs.Zoom(omega=0.6))
    ok = nqcs.PaperETM(gamma=1.0, rho=0.1, lambda_bar=0.5, W=nqcs.WeightedW(0.49))
    assert linear_loop(trigger=ok, quantizer=q, zoom=nqcs.Zoom(omega=0.6)).networks[0].trigger.W.omega == 0.49
    assert nqcs.omega_interval(linear_loop(quantizer=q, zoom=nqcs.Zoom(omega=0.6)).networks[0]) == (0.0, 0.5)
    # no quantized node: no upper limit
    assert linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.1, lambda_bar=0.5, W=nqcs.WeightedW(50.0)))
    assert ra.w_omega_default() == 0.25 and ra.w_omega_interval() == (0.0, 0.5)
    with pytest.raises(ValueError, match="omega=0.0 must be positive"):
        nqcs.WeightedW(0.0)
    with pytest.raises(ValueError, match="WeightedW: unknown channel 'mu'"):
        nqcs.WeightedW(0.1, ("eta", "mu"))


@pytest.mark.parametrize("make", [lambda ch: nqcs.NormW(ch), lambda ch: nqcs.WeightedW(0.1, ch)])
def test_a_channel_given_twice_is_refused(make):
    with pytest.raises(ValueError, match=r"channel\(s\) \['eta'\] given more than once"):
        make(("eta", "eta"))


@pytest.mark.parametrize("decision", [False, True, np.False_, np.array(True)])
def test_a_trigger_returning_a_bool_is_a_type_error_naming_it(decision):
    """A bool is a decision, not Gamma_i: False would read as Gamma = 0 >= 0 and send every sample."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class BoolTrigger(nqcs.Trigger):
        def evaluate(self, z, e, mu, m, kappa, layout):
            return decision

    with pytest.raises(TypeError, match=r"network 'net': trigger BoolTrigger returned .* at t=0\.05; evaluate must "
                                        r"return one number, Gamma_i \(eq 25\), not a bool"):
        nqcs.simulate(linear_loop(trigger=BoolTrigger()), 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
