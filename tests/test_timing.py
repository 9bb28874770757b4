"""Timing laws against Assumption 2; every validation rule names the field and the value."""
import math
import numpy as np
import pytest
from hypothesis import given, strategies as st

import nqcs
from nqcs.timing import Bounds, Constant, Trace, Uniform, arrival_times, schedule
from helpers import linear_loop


@st.composite
def bounds(draw):
    T = draw(st.floats(1e-3, 1.0))
    eps = draw(st.floats(0.05, 0.95)) * T
    Delta = draw(st.floats(0.0, 1.0)) * T
    return Bounds(T=T, Delta=Delta, eps=eps)


@given(bounds(), st.integers(0, 2**32 - 1))
def test_uniform_draws_respect_assumption_2(b, seed):
    times, delays = schedule(Uniform(), b, np.random.default_rng(seed), 50 * b.T)
    h = np.diff(np.concatenate(([0.0], times)))
    assert np.all(h >= b.eps * (1 - 1e-12)) and np.all(h <= b.T * (1 + 1e-12))
    h_next = np.append(h[1:], np.inf)                    # each delay is bounded by the following interval
    assert np.all(delays >= 0) and np.all(delays <= np.minimum(b.Delta, h_next) * (1 + 1e-12))


@given(bounds(), st.integers(0, 2**32 - 1))
def test_simulated_delays_and_arrival_order(b, seed):
    sysm = linear_loop(T=b.T, Delta=b.Delta, eps=b.eps, timing="uniform", n_networks=2)
    res = nqcs.simulate(sysm, 30 * b.T, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=seed, max_step=b.T / 2)
    for i in range(2):
        ev = res.events(i)
        s = ev["t"][ev["kind"] == 0]
        a = ev["t"][ev["kind"] == 1]
        h_next = np.append(np.diff(s), np.inf)          # the interval that follows each sample
        d = a - s[:a.size]
        assert np.all(d >= 0) and np.all(d <= np.minimum(b.Delta, h_next[:a.size]) * (1 + 1e-9) + 1e-15)
        # every arrival precedes its network's next sampling instant (in the event order, too)
        order = np.flatnonzero(res.event_network == i)
        kinds = res.event_kind[order]
        assert np.all(kinds[0::2] == 0) and np.all(kinds[1::2] == 1)
        assert np.all(a[:s.size - 1] <= s[1:][: a[:s.size - 1].size])
        assert np.all(res.samples >= res.transmissions)


def test_constant_schedule_is_exact_at_the_horizon():
    times, delays = schedule(Constant(), Bounds(T=0.01, Delta=0.0015), np.random.default_rng(0), 23.0)
    assert times.size == 2300 and times[-1] == 23.0 and np.all(delays == 0.0015)
    times, _ = schedule(Constant(), Bounds(T=0.01), np.random.default_rng(0), 1.0, tau0=0.01)
    assert times[0] == 0.0 and times.size == 101


def test_trace_law_and_its_errors():
    tr = Trace([0.1, 0.2], [0.05, 0.0], repeat=True)
    times, delays = schedule(tr, Bounds(T=0.2, Delta=0.1), np.random.default_rng(0), 1.0)
    assert np.allclose(times[:4], [0.1, 0.3, 0.4, 0.6]) and delays[:4].tolist() == [0.05, 0.0, 0.05, 0.0]
    times, delays = schedule(Trace([0.1, 0.2, 0.1], [0.05, 0.1, 0.0]), Bounds(T=0.2, Delta=0.1),
                             np.random.default_rng(0), 0.4)
    assert np.allclose(times, [0.1, 0.3, 0.4]) and np.allclose(delays, [0.05, 0.1, 0.0])
    assert times[1] + delays[1] == times[2]                 # a delay equal to its interval lands on the next sample
    with pytest.raises(ValueError, match="trace ends at t=0.30000000000000004, before the horizon t_final=1.0"):
        schedule(Trace([0.1, 0.2]), Bounds(T=0.2), np.random.default_rng(0), 1.0)
    with pytest.raises(ValueError, match=r"network 'n': trace intervals\[1\]=0.5 exceeds the MASP T=0.2"):
        Trace([0.1, 0.5]).check(Bounds(T=0.2), "network 'n'")
    with pytest.raises(ValueError, match=r"trace delays\[0\]=0.15 exceeds the MAD Delta=0.1"):
        Trace([0.1], [0.15]).check(Bounds(T=0.2, Delta=0.1), "network 'n'")
    with pytest.raises(ValueError, match=r"trace delays\[0\]=0.15 exceeds the next interval"):
        Trace([0.2, 0.1], [0.15, 0.0]).check(Bounds(T=0.2, Delta=0.2), "network 'n'")
    with pytest.raises(ValueError, match="3 delays given for 2 intervals"):
        Trace([0.1, 0.1], [0.0, 0.0, 0.0])


def _net(**kw):
    args = dict(name="arm1", nodes=[nqcs.Node("a", ["yp[0]"])], T=0.01)
    args.update(kw)
    return nqcs.Network(**args)


@pytest.mark.parametrize("kw, match", [
    (dict(T=0.0), "network 'arm1': MASP T=0.0 must be positive"),
    (dict(T=-0.01), "network 'arm1': MASP T=-0.01 must be positive"),
    (dict(T=float("nan")), "network 'arm1': T=nan must be finite"),
    (dict(Delta=0.02), "network 'arm1': delay bound Delta=0.02 must not exceed the sampling bound T=0.01"),
    (dict(Delta=-0.001), "network 'arm1': MAD Delta=-0.001 must be non-negative"),
    (dict(Delta=float("nan")), "network 'arm1': Delta=nan must be finite"),
    (dict(eps=0.01), "network 'arm1': minimal interval eps=0.01 must be smaller than T=0.01"),
    (dict(eps=0.02), "network 'arm1': minimal interval eps=0.02 must be smaller than T=0.01"),
    (dict(eps=-0.001), "network 'arm1': minimal interval eps=-0.001 must be positive"),
    (dict(eps=float("nan")), "network 'arm1': eps=nan must be finite"),
    (dict(timing="uniform"), "network 'arm1': timing 'uniform' needs the minimal interval eps"),
    (dict(timing="poisson"), "unknown timing law 'poisson'; valid names"),
    (dict(timing=Constant(period=0.02)), "network 'arm1': timing period=0.02 exceeds the MASP T=0.01"),
    (dict(timing=Constant(delay=0.005)), r"network 'arm1': timing delay=0.005 exceeds min\(Delta, h\)=0.0"),
    (dict(tau0=0.5), r"network 'arm1': tau0=0.5 must lie in \[0.0, 0.01\]"),
])
def test_network_bounds_validation_names_network_field_value(kw, match):
    with pytest.raises(ValueError, match=match):
        _net(**kw)


def test_bad_kinds_raise_type_error():
    with pytest.raises(TypeError, match="network 'arm1': T must be a real number, got 'fast'"):
        _net(T="fast")


@pytest.mark.parametrize("engine", ["reference", "fast"])
@pytest.mark.parametrize("T", [0.05, 0.01, 0.014, 0.1])
def test_a_delay_equal_to_the_interval_is_legal_and_runs(engine, T):
    """Assumption 2 allows tau_j = h_j: the arrival then coincides with the next sample, exactly."""
    sysm = linear_loop(T=T, Delta=T)
    res = nqcs.simulate(sysm, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine=engine)
    assert res.success and res.samples[0] == int(2.0 / T + 1e-9)
    arr = res.event_t[res.event_kind == 1]
    smp = res.event_t[res.event_kind == 0]
    assert arr.size == smp.size - 1 and np.array_equal(arr, smp[1:])   # each arrival at the next sample
    # in the log, each arrival comes before the sample at the same instant
    k_arr = np.flatnonzero(res.event_kind == 1)
    assert np.all(res.event_kind[k_arr + 1] == 0) and np.all(res.event_t[k_arr + 1] == res.event_t[k_arr])


@given(st.lists(st.floats(1e-3, 1.0), min_size=2, max_size=50), st.floats(0.0, 1.0))
def test_arrival_times_never_pass_the_next_sample(h, frac):
    times = np.cumsum(h)
    delays = np.minimum(frac * np.asarray(h[1:] + [h[-1]]), np.asarray(h[1:] + [h[-1]]))
    delays[:-1] = np.asarray(h[1:])                            # the largest legal delay: the next interval
    arr = arrival_times(times, delays)
    assert np.all(arr[:-1] <= times[1:]) and np.all(arr >= times)
    assert np.all(np.abs(arr - (times + delays)) <= 4 * np.finfo(float).eps * np.abs(times + delays))


@given(st.floats(1e-3, 0.1), st.floats(1e-12, 0.99), st.floats(0.1, 20.0), st.integers(0, 2 ** 31))
def test_the_memory_estimate_counts_at_least_the_samples_drawn(T, eps_frac, t_final, seed):
    b = Bounds(T=T, Delta=0.0, eps=eps_frac * T)
    for law in (Uniform(), Constant(), Trace([eps_frac * T, T], repeat=True)):
        times, _ = schedule(law, b, np.random.default_rng(seed), t_final)
        est = law.max_samples(b, t_final)
        assert times.size <= est
        # not wasteful: Uniform's estimate adds 5 standard deviations of the count (about
        # 2.9*sqrt(n)) and 3, so a short run may draw well under a third of it
        assert est <= max(3 * times.size, times.size + 3 * math.sqrt(times.size + 1) + 13)


def test_a_cheap_run_with_a_tiny_eps_is_not_refused():
    res = nqcs.simulate(linear_loop(T=0.01, Delta=0.0, eps=1e-12, timing="uniform"), 10.0, xp0=[1.0, 0.0],
                        xr0=[0.0, 0.0], store="events", engine="reference")
    assert res.success and 1500 < res.samples[0] < 2500


def test_a_tiny_eps_draws_what_the_run_uses_not_t_final_over_eps():
    """Blocks are sized from the mean interval (eps + T)/2: memory follows the ~2000 samples, not 1e10 / eps."""
    import tracemalloc

    b = Bounds(T=0.01, Delta=0.005, eps=1e-9)
    schedule(Uniform(), b, np.random.default_rng(0), 0.1)         # imports and compiles outside the measure
    tracemalloc.start()
    try:
        times, _ = schedule(Uniform(), b, np.random.default_rng(1), 10.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert 1500 < times.size < 2500 and peak < 1_000_000


class _OneByOne(nqcs.timing.TimingLaw):
    """A law without ``block``: ``schedule`` draws it pair by pair (the reference for the blocked path)."""

    def __init__(self, law):
        self.law = law

    def check(self, bounds, where):
        self.law.check(bounds, where)

    def draws(self, bounds, rng):
        return self.law.draws(bounds, rng)


@pytest.mark.parametrize("law", [Uniform(), Constant()])
@pytest.mark.parametrize("tau0", [0.0, 0.004])
def test_blocks_of_any_size_give_the_draws_one_by_one(monkeypatch, law, tau0):
    """Many small blocks (and the block that passes the horizon) give bit for bit the pairs drawn one at a time."""
    b = Bounds(T=0.01, Delta=0.01, eps=1e-4)
    want = schedule(_OneByOne(law), b, np.random.default_rng(7), 8.0, tau0)
    monkeypatch.setattr(nqcs.timing, "_MAX_BLOCK", 64)
    got = schedule(law, b, np.random.default_rng(7), 8.0, tau0)
    assert want[0].size > 10 * 64
    for w, g in zip(want, got):
        assert np.array_equal(w, g)
