"""method="rk45": Dormand-Prince 5(4) with error control in both engines.

Known answers: the order of the method (a linear flow against expm), SciPy's RK45 on a flow without
events (the same step-size rule, so the same steps), the requested tolerance against a tight DOP853
solve across events, and identical decisions in both engines.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import nqcs
from nqcs.examples import robot_arms as ra
from helpers import A, assert_same, linear_loop

X0 = np.array([1.0, -0.5])


def quiet_loop(T=10.0):
    """A plant and its reference flowing freely (controller gain 0), one network sampling only at T."""
    plant = nqcs.System.linear(A, [[0.0], [1.0]], np.eye(2), name="plant")
    net = nqcs.Network("net", [nqcs.Node("y", ("yp", "yr"))], T=T)
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain(np.zeros((1, 4))), networks=[net])


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_fifth_order_convergence_on_a_linear_flow(engine):
    """Steps forced by max_step (a loose rtol never shrinks them): the error falls as h^5."""
    exact = expm(A * 2.0) @ X0
    errs = []
    hs = [0.2, 0.1, 0.05]
    for h in hs:
        r = nqcs.simulate(quiet_loop(), 2.0, xp0=X0, xr0=[0.0, 0.0], method="rk45", rtol=1.0, atol=1.0,
                          max_step=h, engine=engine, store="events")
        errs.append(np.max(np.abs(r.x_p[-1] - exact)))
    order = np.polyfit(np.log(hs), np.log(errs), 1)[0]
    assert 4.6 < order < 5.6, (order, errs)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_flow_without_events_takes_scipys_rk45_steps(engine):
    """One flow from 0 to 2: the same initial step, controller and truncation as SciPy's RK45."""
    for rtol, atol in ((1e-3, 1e-6), (1e-7, 1e-10)):
        r = nqcs.simulate(quiet_loop(), 2.0, xp0=X0, xr0=[0.3, 0.1], method="rk45", rtol=rtol, atol=atol,
                          engine=engine, store="events")
        x0 = np.concatenate((X0, [0.3, 0.1]))
        Af = np.kron(np.eye(2), A)
        sol = solve_ivp(lambda t, x: Af @ x, (0.0, 2.0), x0, method="RK45", rtol=rtol, atol=atol)
        ours = np.concatenate((r.x_p[-1], r.x_r[-1]))
        assert np.allclose(ours, sol.y[:, -1], rtol=1e-11, atol=1e-13), (ours - sol.y[:, -1])
        exact = expm(Af * 2.0) @ x0
        assert not np.allclose(ours, exact, rtol=1e-12, atol=0) or rtol < 1e-6    # a real tolerance, not exact


def test_the_requested_tolerance_holds_across_events_on_the_paper_case():
    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, store="events")
    truth = nqcs.simulate(sysm, 2.0, engine="reference", method="dop853", rtol=1e-12, atol=1e-14, **kw)
    x_true = np.concatenate((truth.x_p[-1], truth.x_r[-1]))
    errs = []
    for rtol in (1e-4, 1e-7):
        r = nqcs.simulate(sysm, 2.0, engine="fast", method="rk45", rtol=rtol, atol=rtol * 1e-3, **kw)
        assert np.array_equal(r.event_transmitted, truth.event_transmitted)      # the same decisions
        errs.append(np.max(np.abs(np.concatenate((r.x_p[-1], r.x_r[-1])) - x_true)))
    assert errs[0] < 1e-4 * 100 and errs[1] < 1e-7 * 100
    assert errs[1] <= errs[0]


def test_both_engines_take_the_same_steps_and_decisions():
    etm = nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=nqcs.WeightedW(0.1))
    for sysm in (linear_loop(trigger=etm, Delta=0.02), ra.build("tod", "event", T=0.014, Delta=0.0025)):
        x = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0]) if sysm.plant.n_states == 2 else dict(xp0=ra.XP0, xr0=ra.XR0)
        kw = dict(method="rk45", rtol=1e-6, atol=1e-9, **x)
        assert_same(nqcs.simulate(sysm, 2.0, engine="fast", **kw), nqcs.simulate(sysm, 2.0, engine="reference", **kw))


def test_rk45_options_are_validated():
    with pytest.raises(ValueError, match="max_step"):
        nqcs.simulate(quiet_loop(), 1.0, xp0=X0, xr0=X0, method="rk4", max_step=float("inf"))
    r = nqcs.simulate(quiet_loop(), 1.0, xp0=X0, xr0=X0, method="rk45", max_step=float("inf"), rtol=1e-6)
    assert r.meta["max_step"] == float("inf") and r.meta["engine"] == "fast"
    with pytest.raises(ValueError, match="unknown method 'rk23'; valid: \\['rk4', 'rk45', 'dop853'\\]"):
        nqcs.simulate(quiet_loop(), 1.0, xp0=X0, xr0=X0, method="rk23")
