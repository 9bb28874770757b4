"""The reference engine against the hybrid model (13): time domain, flows, jumps, divergence."""
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import nqcs
from nqcs.examples import robot_arms as ra
from helpers import A, B, ErrorThreshold, linear_loop, linear_plant, pd_controller


def _well_formed(res):
    dt, dj = np.diff(res.t), np.diff(res.j)
    assert np.all(dt >= 0) and np.all(dj >= 0)
    assert np.all((dt > 0) ^ (dj > 0))               # exactly one of t, j grows per step
    assert np.all(dj <= 1)
    assert np.array_equal(np.sort(res.event_j), res.event_j) and np.array_equal(res.event_j,
                                                                               np.arange(1, res.event_j.size + 1))
    jump_rows = np.flatnonzero(dj == 1) + 1            # j grows only at jumps, one per logged event
    assert np.array_equal(res.j[jump_rows], res.event_j)
    assert np.array_equal(res.t[jump_rows], res.event_t)


@given(st.sampled_from(["round-robin", "try-once-discard"]), st.integers(1, 2), st.floats(0.0, 0.3),
       st.floats(0.0, 1.0), st.integers(0, 2**31))
def test_hybrid_time_domain_is_well_formed(protocol, n_networks, threshold, tau0_frac, seed):
    sysm = linear_loop(protocol=protocol, trigger=ErrorThreshold(threshold), T=0.05, Delta=0.03, eps=0.005,
                       timing="uniform", n_networks=n_networks, amp=2.0, tau0=0.05 * tau0_frac)
    res = nqcs.simulate(sysm, 1.5, xp0=[1.0, 0.0], xr0=[0.2, 0.0], seed=seed, max_step=0.01)
    _well_formed(res)
    assert np.all(res.transmissions <= res.samples)
    assert res.t[-1] == 1.5
    # b is 1 exactly between a sampling jump and its arrival; kappa counts transmissions
    for i in range(n_networks):
        assert res.kappa[-1, i] == res.transmissions[i]
    after = np.flatnonzero(np.diff(res.j) == 1) + 1
    for k, row in zip(range(res.event_j.size), after):
        assert res.b[row, res.event_network[k]] == (1 if res.event_kind[k] == 0 else 0)
        if res.event_kind[k] == 0:
            assert res.tau[row, res.event_network[k]] == 0.0


def test_same_seed_same_run_and_different_seed_differs():
    sysm = linear_loop(T=0.05, Delta=0.02, eps=0.01, timing="uniform")
    r1 = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=7)
    r2 = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=7)
    r3 = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=8)
    assert r1 == r2 and not np.array_equal(r1.event_t, r3.event_t)


def test_a_run_without_a_seed_records_the_entropy_that_redoes_it():
    # seed=None draws fresh OS entropy (from a pool, simulate.fresh_entropy) and records it: the recorded value
    # as the seed gives the same run, as numpy's SeedSequence(None) and SeedSequence(entropy) do; two unseeded
    # runs differ; a SeedSequence of the caller's is spawned from at every run (numpy's rule)
    sysm = linear_loop(T=0.05, Delta=0.02, eps=0.01, timing="uniform")
    kw = dict(xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    a, b = nqcs.simulate(sysm, 1.0, **kw), nqcs.simulate(sysm, 1.0, **kw)
    assert a.meta["seed_entropy"] != b.meta["seed_entropy"] and not np.array_equal(a.event_t, b.event_t)
    again = nqcs.simulate(sysm, 1.0, seed=int(a.meta["seed_entropy"]), **kw)
    assert np.array_equal(again.event_t, a.event_t) and np.array_equal(again.x_p, a.x_p)
    ss = np.random.SeedSequence(5)
    first, second = nqcs.simulate(sysm, 1.0, seed=ss, **kw), nqcs.simulate(sysm, 1.0, seed=ss, **kw)
    assert ss.n_children_spawned == 2 and not np.array_equal(first.event_t, second.event_t)
    const = linear_loop(T=0.05, Delta=0.02)                  # draws nothing: spawned from all the same
    nqcs.simulate(const, 0.2, seed=ss, **kw)
    assert ss.n_children_spawned == 3


def test_a_forked_child_never_reuses_its_parents_entropy():
    import multiprocessing as mp

    from nqcs.simulate import fresh_entropy

    if "fork" not in mp.get_all_start_methods():
        pytest.skip("no fork here")
    fresh_entropy()                                       # the pool is filled in the parent
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as pool:
        child = pool.apply(fresh_entropy)
    assert child != fresh_entropy()


@pytest.mark.parametrize("protocol", ["round-robin", "try-once-discard"])
def test_rk4_and_dop853_agree_with_identical_decisions_on_the_arms(protocol):
    """The robot arms, quantized, event-triggered (with skips): RK4 vs solve_ivp(DOP853, rtol=1e-10)."""
    sysm = ra.build(protocol, "event", T=0.01, Delta=0.0015, rho_fraction=100.0, allow_uncertified=True,
                    quantizer_range=50.0, mu_min=1e-3)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0)
    fine = nqcs.simulate(sysm, 3.0, method="rk4", max_step=2.5e-4, **kw)
    ref = nqcs.simulate(sysm, 3.0, method="dop853", rtol=1e-10, atol=1e-12, **kw)
    assert (~fine.event_transmitted[fine.event_kind == 0]).any()      # decisions worth comparing
    for k in ("event_t", "event_kind", "event_node", "event_transmitted", "event_network"):
        assert np.array_equal(getattr(fine, k), getattr(ref, k)), k
    assert np.max(np.abs(fine.x_p[-1] - ref.x_p[-1])) < 1e-6
    assert np.max(np.abs(fine.x_r[-1] - ref.x_r[-1])) < 1e-6


def test_engine_agrees_with_a_hand_written_solve_ivp_loop():
    """An independent loop, written as a user would: RR over three nodes, time-triggered, with delays."""
    T, D, tf = 0.05, 0.02, 2.0
    sysm = linear_loop(T=T, Delta=D, amp=1.0)
    res = nqcs.simulate(sysm, tf, xp0=[1.0, 0.0], xr0=[0.0, 0.0], max_step=1e-3)

    def ff(t):
        return np.sin(2 * t)

    def rhs(t, x, held):
        xp, xr = x[:2], x[2:]
        u = held[4] + held[5]                                   # u_c^ + u_f^
        return np.concatenate((A @ xp + B[:, 0] * u, A @ xr + B[:, 0] * ff(t)))

    x = np.array([1.0, 0.0, 0.0, 0.0])
    uc = lambda h: -(h[0] - h[2]) - (h[1] - h[3])  # noqa: E731  (y^_p, y^_r) -> u_c
    held = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])              # yp1, yp2, yr1, yr2, uc, uf
    held[4], held[5] = uc(held), ff(0.0)
    nodes = [(0, 2), (1, 3), (4, 5)]
    t, k, events = 0.0, 0, []
    while True:
        ts = (k + 1) * T
        if ts > tf:
            break
        for a, b in ((t, ts), (ts, ts + D)):
            if b > a:
                x = solve_ivp(rhs, (a, b), x, method="DOP853", rtol=1e-11, atol=1e-13, args=(held,)).y[:, -1]
            if b == ts:
                live = np.array([x[0], x[1], x[2], x[3], uc(held), ff(ts)])
                idx = nodes[k % 3]
                payload = live[list(idx)]
        held[list(idx)] = payload
        t = ts + D
        k += 1
    x = solve_ivp(rhs, (t, tf), x, method="DOP853", rtol=1e-11, atol=1e-13, args=(held,)).y[:, -1]
    assert np.max(np.abs(res.x_p[-1] - x[:2])) < 1e-6 and np.max(np.abs(res.x_r[-1] - x[2:])) < 1e-6


@pytest.mark.parametrize("delay", [0.0, 0.013])
def test_linear_loop_matches_exact_zoh_discretisation(delay):
    h, K = 0.05, np.array([[1.5, 0.7]])
    node = nqcs.Node("y", ("yp",))
    net = nqcs.Network("net", [node], T=h, Delta=delay)
    sysm = nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(K[0]), networks=[net])
    x0 = np.array([1.0, -0.5])
    res = nqcs.simulate(sysm, 3.0, xp0=x0, xr0=[0.0, 0.0], max_step=1e-3)

    def phi_gamma(s):
        M = expm(np.block([[A, B], [np.zeros((1, 3))]]) * s)
        return M[:2, :2], M[:2, 2:]

    x, u_old, k = x0.copy(), -K @ x0, 0
    samples = np.flatnonzero(res.event_kind == 0)
    for ev in samples:
        # state at the sampling instant k+1 from the previous one, exactly
        P1, G1 = phi_gamma(delay)
        P2, G2 = phi_gamma(h - delay)
        if k == 0:
            x = phi_gamma(h)[0] @ x + phi_gamma(h)[1] @ u_old
        else:
            xm = P1 @ x + G1 @ u_old
            u_old = -K @ x
            x = P2 @ xm + G2 @ u_old
        row = np.flatnonzero(res.j == res.event_j[ev])[0]
        assert np.max(np.abs(res.x_p[row] - x)) < 1e-9, (k, res.event_t[ev])
        k += 1
    assert k == 60


def test_divergence_reports_when_and_where():
    unstable = nqcs.System.linear([[0.0, 1.0], [10.0, 0.0]], B, np.eye(2), name="unstable")
    net = nqcs.Network("net", [nqcs.Node("y", ("yp",))], T=0.05)
    sysm = nqcs.NetworkedSystem(plant=unstable, controller=pd_controller((0.0, 0.0)), networks=[net])
    res = nqcs.simulate(sysm, 20.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], max_norm=1e3)
    assert res.status == "diverged" and not res.success
    assert "diverged at t=" in res.message and ", j=" in res.message and "x_p.x" in res.message
    assert res.t[-1] < 20.0 and np.max(np.abs(res.x_p[-1])) > 1e3


def test_direct_signals_have_zero_network_error():
    net = nqcs.Network("net", [nqcs.Node("y", ("yp",))], T=0.05, Delta=0.01)
    sysm = nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(), networks=[net])
    res = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert np.all(res.e[:, 2:] == 0)                     # y_r, u_f, u_c travel directly
    assert np.any(res.e[:, :2] != 0)


def test_a_run_too_large_for_memory_is_refused_before_it_starts():
    from nqcs.errors import TooLargeError
    from nqcs.simulate import memory_estimate
    from nqcs.compile import compile_model

    sysm = linear_loop(T=1e-9, Delta=0.0)
    with pytest.raises(TooLargeError, match=r"needs about [0-9.e+]+ GiB \(1e\+10 sampling instants over t_final=10"):
        nqcs.simulate(sysm, 10.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    with pytest.raises(MemoryError):                              # what it would have become
        nqcs.simulate(sysm, 10.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], store="events")
    est = memory_estimate(compile_model(linear_loop(T=0.01, Delta=0.0)), 1.0, 1)
    res = nqcs.simulate(linear_loop(T=0.01, Delta=0.0), 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert res.samples[0] <= est["samples"] <= res.samples[0] + 2 and res.t.size <= est["rows"]


def _wide_loop(n):
    """A chain of ``n`` states measured through its first two: many states per stored point."""
    A = -np.eye(n) + np.diag(np.ones(n - 1), 1)
    plant = nqcs.System.linear(A, np.eye(n)[:, -1:], np.eye(n)[:2], name="chain")
    net = nqcs.Network("net", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.01, Delta=0.005)
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, -1.0, 1.0, 1.0]]),
                                networks=[net])


@pytest.mark.parametrize("engine, store, t_final, n", [("reference", "events", 4.0, 2), ("reference", "full", 2.0, 2),
                                                       ("fast", "full", 10.0, 12)])
def test_the_memory_estimate_covers_what_a_run_allocates(engine, store, t_final, n):
    """What the estimate allows must not reach MemoryError: the traced peak of a run stays below it (the
    reference engine keeps Python objects per event and per point; the compiled one copies the states)."""
    import tracemalloc

    from nqcs.compile import compile_model
    from nqcs.simulate import memory_estimate

    sysm = _wide_loop(n)
    kw = dict(xp0=np.ones(n), xr0=np.zeros(n), engine=engine, store=store, max_step=0.01)
    nqcs.simulate(sysm, 0.1, **kw)                                   # compile and import outside the measure
    tracemalloc.start()
    try:
        res = nqcs.simulate(sysm, t_final, **kw)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = memory_estimate(compile_model(sysm), t_final, {"events": 0, "full": 1}[store], engine)
    assert res.success and res.t.size <= est["rows"] and peak < est["bytes"]


@dataclass(frozen=True)
class SubZoom(nqcs.Zoom):
    """A Zoom subclass (the compiled engine runs Zoom's own rule only: this one falls back)."""


def test_a_fallback_to_the_reference_engine_is_checked_with_its_own_memory_estimate(monkeypatch):
    import sys

    from nqcs.compile import compile_model
    from nqcs.errors import TooLargeError

    sim = sys.modules["nqcs.simulate"]                                   # the module, not the function
    sysm = linear_loop(T=0.01, Delta=0.0, quantizer=nqcs.UniformQuantizer(0.05),
                       zoom=SubZoom(mu0=1.0))                               # a Zoom subclass: not compiled
    model = compile_model(sysm)
    fast, ref = (sim.memory_estimate(model, 100.0, 0, e)["bytes"] for e in ("fast", "reference"))
    monkeypatch.setattr(sim, "_available_memory", lambda: (fast + ref) / 2 / 0.8)   # enough for fast only
    monkeypatch.setattr(sim, "_SMALL_RUN", 0.0)                                       # checked however small
    with pytest.warns(nqcs.FallbackWarning), pytest.raises(TooLargeError, match="needs about"):
        nqcs.simulate(sysm, 100.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], store="events")


def test_ctrl_c_stops_a_compiled_run_within_a_second():
    import _thread
    import threading
    import time

    from nqcs.examples import robot_arms as ra

    sysm = ra.build("rr", "time", T=1e-3, Delta=0.0)
    nqcs.simulate(sysm, 0.05, xp0=ra.XP0, xr0=ra.XR0, store="events", engine="fast")        # compiled already
    timer = threading.Timer(0.3, _thread.interrupt_main)
    t0 = time.perf_counter()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            nqcs.simulate(sysm, 3000.0, xp0=ra.XP0, xr0=ra.XR0, store="events", engine="fast")   # ~4 s of work
    finally:
        timer.cancel()
    assert time.perf_counter() - t0 < 1.5
