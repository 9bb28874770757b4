"""User pieces (W, phi, triggers, protocols with state, quantizers) in the compiled engine.

Each is checked against an independent answer (a built-in piece with the same rule, or the rule
itself read off the event log), and against the reference engine. The pieces live in
tests/user_pieces.py, written as a user would.
"""
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import nqcs
import user_pieces as U
from helpers import assert_same, e_before_jumps, linear_loop

KW = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0])


def both(sysm, t=2.0, **kw):
    kw = {**KW, **kw}
    fast = nqcs.simulate(sysm, t, engine="fast", **kw)
    ref = nqcs.simulate(sysm, t, engine="reference", **kw)
    assert fast.meta["engine"] == "fast", fast.meta["engine_info"]
    assert_same(fast, ref)
    return fast


def test_a_user_w_equal_to_weighted_w_gives_its_event_log():
    """The example's W as a plain function: the same decisions as the built-in WeightedW(0.1)."""
    etm = dict(gamma=10.0, rho=0.1, lambda_bar=0.5)
    user = both(linear_loop(trigger=nqcs.PaperETM(W=U.example_w, **etm)))
    builtin = both(linear_loop(trigger=nqcs.PaperETM(W=nqcs.WeightedW(0.1), **etm)))
    samples = user.event_kind == 0
    assert 0 < (user.event_transmitted & samples).sum() < samples.sum()      # the ETM skips some samples
    for k in ("event_t", "event_node", "event_transmitted"):
        assert np.array_equal(getattr(user, k), getattr(builtin, k)), k
    assert np.allclose(user.event_gamma, builtin.event_gamma, rtol=1e-12, equal_nan=True)
    assert user.meta["engine_info"]["kernel_cache"].startswith("cached")


def test_a_plain_user_w_is_inlined_and_one_numba_cannot_inline_is_called():
    """A plain user W is inlined into the kernel (its hook); one numba compiles but cannot inline (an object-
    mode block) runs compiled all the same, called, with the decisions of the built-in W."""
    import sys

    etm = dict(gamma=10.0, rho=0.1, lambda_bar=0.5)
    builtin = both(linear_loop(trigger=nqcs.PaperETM(W=nqcs.WeightedW(0.1), **etm)))
    for w, inlined in ((U.example_w, "always"), (U.objmode_w, "never")):
        res = both(linear_loop(trigger=nqcs.PaperETM(W=w, **etm)))
        mod = sys.modules[Path(res.meta["engine_info"]["kernel_cache"].split(": ", 1)[1]).stem]
        assert mod.u0.targetoptions.get("inline", "never") == inlined, w.__name__
        assert np.array_equal(res.event_transmitted, builtin.event_transmitted), w.__name__
        assert np.allclose(res.event_gamma, builtin.event_gamma, rtol=1e-12, equal_nan=True)


def test_a_piece_numba_cannot_inline_is_not_tried_again_in_the_process(monkeypatch):
    from nqcs.compile import pack

    etm = dict(gamma=10.0, rho=0.1, lambda_bar=0.5, W=U.objmode_w)
    both(linear_loop(trigger=nqcs.PaperETM(**etm)), 0.5)
    calls = []
    real = pack._hook_trials
    monkeypatch.setattr(pack, "_hook_trials", lambda *a: calls.append(a[0].__name__) or real(*a))
    res = both(linear_loop(trigger=nqcs.PaperETM(**etm)), 0.5)        # a new system: prepared again
    assert calls == [] and res.meta["engine"] == "fast"


def test_pieces_with_star_args_run_compiled_as_the_plain_ones():
    """numba's inliner takes no ``*args``: such pieces are called, not inlined, with the plain ones' answers."""
    etm = dict(gamma=10.0, rho=0.1, lambda_bar=0.5)
    zoom = nqcs.Zoom(mu0=1.0, omega=0.995)
    pairs = [(dict(trigger=nqcs.PaperETM(W=U.star_w, **etm)), dict(trigger=nqcs.PaperETM(W=U.example_w, **etm))),
             (dict(trigger=nqcs.PaperETM(phi=U.star_phi, **etm)), dict(trigger=nqcs.PaperETM(phi=U.tracking_phi, **etm))),
             (dict(trigger=U.StarTrigger(0.01)), dict(trigger=U.EnergyTrigger(0.01))),
             (dict(protocol=U.StarCycle()), dict(protocol=U.SampleCycle())),
             (dict(quantizer=U.StarGrid(0.05), zoom=zoom, trigger="time"),
              dict(quantizer=U.GridQuantizer(0.05), zoom=zoom, trigger="time"))]
    for star, plain in pairs:
        a, b = both(linear_loop(**star), 1.0), both(linear_loop(**plain), 1.0)
        assert a.agrees_with(b), star


def test_a_piece_numba_fails_on_in_its_own_way_falls_back_naming_it():
    """numba's compiler raises a plain AssertionError on a W with ``**kw`` (no NumbaError): a fallback naming
    the W, never that bare error out of simulate."""
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=U.kw_w))
    with pytest.warns(nqcs.FallbackWarning, match=r"network 'net': trigger W kw_w: numba cannot compile .*kw_w"):
        res = nqcs.simulate(sysm, 0.5, **KW)
    assert res.meta["engine"] == "reference" and res.success


def test_a_user_phi_equal_to_the_tracking_phi():
    etm = dict(gamma=10.0, rho=0.1, lambda_bar=0.5, W=nqcs.WeightedW(0.1))
    user = both(linear_loop(trigger=nqcs.PaperETM(phi=U.tracking_phi, **etm)))
    builtin = both(linear_loop(trigger=nqcs.PaperETM(**etm)))
    assert np.array_equal(user.event_transmitted, builtin.event_transmitted)
    assert np.allclose(user.event_gamma, builtin.event_gamma, rtol=1e-12, equal_nan=True)


def test_a_user_trigger_transmits_iff_its_own_rule_holds():
    thr = 0.02
    res = both(linear_loop(trigger=U.EnergyTrigger(thr)))
    samples = res.event_kind == 0
    e = e_before_jumps(res)[samples]
    net = res.event_network[samples]
    # the network's local error is its own entries of e (one network: every networked entry)
    lay = linear_loop(trigger=U.EnergyTrigger(thr)).layouts[0]
    energy = np.sum(e[:, lay.global_index] ** 2, axis=1)
    assert np.all(net == 0)
    assert np.allclose(res.event_gamma[samples], energy - thr, atol=1e-12)
    assert np.array_equal(res.event_transmitted[samples], energy - thr >= 0)
    assert 0 < (res.event_transmitted & samples).sum() < samples.sum()


def test_a_user_protocol_with_an_int_state_picks_by_sample_count():
    res = both(linear_loop(protocol=U.SampleCycle()))
    nodes = res.event_node[res.event_kind == 0]
    assert np.array_equal(nodes, np.arange(nodes.size) % 3)


def test_a_user_protocol_with_an_array_state():
    res = both(linear_loop(protocol=U.LeastRecent(), trigger=U.EnergyTrigger(0.01)))
    nodes = res.event_node[res.event_kind == 0]
    assert np.array_equal(nodes, np.arange(nodes.size) % 3)       # least recently chosen: a fair cycle


def test_a_wrong_round_robin_is_caught_against_the_rule():
    """The conformance rule for Round-Robin fails for a protocol that always answers node 0."""
    bad = both(linear_loop(protocol=U.AlwaysFirst()))
    rr = both(linear_loop(protocol="round-robin"))
    tx = rr.event_transmitted & (rr.event_kind == 0)
    assert np.array_equal(rr.event_node[tx], np.arange(tx.sum()) % 3)
    assert not np.array_equal(bad.event_node[bad.event_transmitted & (bad.event_kind == 0)],
                              np.arange(tx.sum()) % 3)


def test_a_user_quantizer_sends_its_own_levels():
    zoom = nqcs.Zoom(mu0=1.0, omega=0.995)
    res = both(linear_loop(quantizer=U.GridQuantizer(0.05), zoom=zoom, trigger="time"))
    # the held value of every networked entry is mu * (a multiple of 0.05) at the mu of its sample
    arrivals = np.flatnonzero((res.event_kind == 1) & res.event_transmitted)
    assert arrivals.size > 10
    sysm = linear_loop(quantizer=U.GridQuantizer(0.05), zoom=zoom)
    lay = sysm.layouts[0]
    mu_before = 1.0 * 0.995 ** np.arange(arrivals.size)            # one arrival per sample, in order
    for k, a in enumerate(arrivals[:50]):
        row = np.flatnonzero(res.j == res.event_j[a])[-1]
        sl = lay.node_slices[res.event_node[a]]
        held = res.zhat[row, lay.global_index[sl]]
        lev = held / (mu_before[k] * 0.05)
        assert np.allclose(lev, np.round(lev), atol=1e-9), (k, lev)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_user_protocol_answering_an_invalid_node_is_an_error(engine):
    with pytest.raises(ValueError, match=r"protocol OutOfRange: select returned node 3; expected an integer in 0\.\.2"):
        nqcs.simulate(linear_loop(protocol=U.OutOfRange()), 0.5, engine=engine, **KW)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_user_w_returning_nan_is_an_error_naming_the_network(engine):
    with pytest.raises(ValueError, match=r"network 'net': trigger PaperETM returned Gamma = NaN at the sampling instant t=0.15"):
        nqcs.simulate(linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=U.nan_w)), 2.0,
                      engine=engine, **KW)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_user_w_that_raises_reaches_the_caller_with_its_message(engine):
    with pytest.raises(ValueError, match="my W refuses kappa >= 1"):
        nqcs.simulate(linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=U.raising_w)), 2.0,
                      engine=engine, **KW)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_an_infinite_phi_is_an_error_not_a_silent_never(engine):
    with pytest.raises(ValueError, match=r"Gamma = NaN .*its W or phi is not finite"):
        nqcs.simulate(linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, phi=U.inf_phi)), 1.0,
                      engine=engine, **KW)


def test_a_zoom_subclass_falls_back_and_its_rule_is_used():
    sysm = linear_loop(quantizer=nqcs.UniformQuantizer(0.05), zoom=U.SlowZoom(mu0=1.0))
    with pytest.warns(nqcs.FallbackWarning, match=r"zoom SlowZoom is a Zoom subclass"):
        r = nqcs.simulate(sysm, 0.3, engine="fast", **KW)
    assert r.meta["engine"] == "reference"
    assert r.mu[-1, 0] == pytest.approx(0.5 ** ((r.event_kind == 1) & (r.event_network == 0)).sum())


def test_a_user_w_returning_an_array_falls_back_with_the_reason():
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=U.array_w))
    with pytest.warns(nqcs.FallbackWarning, match=r"network 'net': trigger W array_w: array_w returns ndarray; it "
                                                  r"must return one number"):
        with pytest.raises(TypeError, match=r"(?s)network 'net', t=[0-9.e-]+: trigger 'paper-etm': W array_w returned "
                                            r"array\(.*it must return one number"):
            nqcs.simulate(sysm, 0.3, **KW)           # the reference engine then names the fault at the first sample


def test_a_lambda_w_runs_compiled_in_this_process_only():
    w = lambda e, mu, m, kappa, b, layout: np.sqrt(np.sum(e * e)) + 0.1  # noqa: E731
    res = both(linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=w)), 1.0)
    assert "per process" in res.meta["engine_info"]["kernel_cache"]


# -- conformance over user pieces: one structure (one kernel), random parameters ----------------------------
N_EXAMPLES = int(os.environ.get("NQCS_CONFORMANCE_EXAMPLES", "60")) // 3

finite = dict(allow_nan=False, allow_infinity=False)


def _user_model(thr, step, omega, gamma, rho, T, Delta, timing, eps, mu0, amp):
    common = dict(T=T, Delta=Delta, eps=eps, timing=timing)
    zoom = nqcs.Zoom(mu0=mu0, omega=omega)
    sensors = nqcs.Network("sensors", [nqcs.Node("y1", ("yp[0]", "yr[0]"), U.GridQuantizer(step), zoom),
                                       nqcs.Node("y2", ("yp[1]", "yr[1]"), U.GridQuantizer(step), zoom)],
                           protocol=U.LeastRecent(),
                           trigger=nqcs.PaperETM(gamma=gamma, rho=rho, lambda_bar=0.5, W=U.example_w,
                                                 phi=U.tracking_phi), **common)
    actuators = nqcs.Network("actuators", [nqcs.Node("u", ("uc[0]", "uf[0]"))], protocol=U.SampleCycle(),
                             trigger=U.EnergyTrigger(thr), **common)
    base = linear_loop(amp=amp)
    return nqcs.NetworkedSystem(plant=base.plant, controller=base.controller, networks=[sensors, actuators],
                                feedforward=base.feedforward)


@settings(max_examples=N_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(thr=st.floats(0.0, 0.2, **finite), step=st.floats(0.005, 0.3, **finite),
       omega=st.sampled_from([1.0, 0.99, 0.5]), gamma=st.floats(0.1, 5.0, **finite), rho=st.floats(0.0, 3.0, **finite),
       T=st.sampled_from([0.02, 0.05, 0.1]), dfrac=st.sampled_from([0.0, 0.5, 1.0]),
       timing=st.sampled_from(["constant", "uniform"]), mu0=st.floats(0.1, 3.0, **finite),
       amp=st.floats(0.0, 2.0, **finite), seed=st.integers(0, 2**31 - 1),
       x0=st.lists(st.floats(-2.0, 2.0, **finite), min_size=2, max_size=2))
def test_user_pieces_run_identically_in_both_engines(thr, step, omega, gamma, rho, T, dfrac, timing, mu0, amp, seed,
                                                     x0):
    sysm = _user_model(thr, step, omega, gamma, rho, T, dfrac * T, timing, 0.5 * T if timing == "uniform" else None,
                       mu0, amp)
    kw = dict(xp0=x0, xr0=[0.0, 0.0], seed=seed)
    fast = nqcs.simulate(sysm, 1.5, engine="fast", **kw)
    assert fast.meta["engine"] == "fast"
    assert_same(fast, nqcs.simulate(sysm, 1.5, engine="reference", **kw))


def test_a_w_returning_a_bool_is_an_error_not_a_number():
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=U.bool_w))
    with pytest.warns(nqcs.FallbackWarning, match="bool_w returns bool; it must return one number"):
        with pytest.raises(TypeError, match="W returned the bool (True|False); it must return a number"):
            nqcs.simulate(sysm, 0.5, **KW)


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_quantizer_returning_nan_is_an_error_in_both_engines(engine):
    sysm = linear_loop(quantizer=U.NaNQuantizer(), zoom=nqcs.Zoom(mu0=1.0))
    with pytest.raises(ValueError, match=r"quantizer NaNQuantizer: quantize returned NaN for a finite input"):
        nqcs.simulate(sysm, 2.0, engine=engine, xp0=[-1.0, 0.5], xr0=[0.0, 0.0])


def test_a_quantizer_whose_length_changes_during_a_compiled_run_is_an_error():
    """The kernel returns Status.QUANTIZER_FAULT (no exception leaves it); the front door names the quantizer."""
    sysm = linear_loop(quantizer=U.LateShortQuantizer(), zoom=nqcs.Zoom(mu0=1.0))
    with pytest.raises(ValueError, match=r"network '[^']+', node '[^']+', t = [0-9.e-]+: quantizer LateShortQuantizer: "
                                         r"quantize returned an array of another length than its input during the run"):
        nqcs.simulate(sysm, 2.0, engine="fast", xp0=[-1.0, 0.5], xr0=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"quantizer LateShortQuantizer: quantize returned shape"):
        nqcs.simulate(sysm, 2.0, engine="reference", xp0=[-1.0, 0.5], xr0=[0.0, 0.0])


def test_the_kernel_codes_of_a_quantizers_fault_are_statuses():
    from nqcs.kernels import fast

    assert fast._K_QUANT == int(nqcs.Status.QUANTIZER_FAULT) and not nqcs.Status.QUANTIZER_FAULT.ends_run
    assert len({fast._Q_SHAPE, fast._Q_NAN, 0, 1}) == 4


def test_a_quantizer_of_the_wrong_shape_names_itself_in_both_engines():
    sysm = linear_loop(quantizer=U.ShortQuantizer(), zoom=nqcs.Zoom(mu0=1.0))
    with pytest.raises(ValueError, match=r"quantizer ShortQuantizer: quantize returned shape \(1,\)"):
        nqcs.simulate(sysm, 0.5, engine="reference", **KW)
    with pytest.warns(nqcs.FallbackWarning, match="quantize must return an array of the input's shape"):
        with pytest.raises(ValueError, match=r"quantizer ShortQuantizer: quantize returned shape \(1,\)"):
            nqcs.simulate(sysm, 0.5, **KW)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(["both", "plant-only", "reference-only"]),
       st.lists(st.one_of(st.floats(-5, 5), st.sampled_from([0.0, -0.0])), min_size=4, max_size=4))
def test_compiled_e_eta_is_the_layouts_e_eta_bit_for_bit(ends, values):
    # nqcs.e_eta (compiled for the kernels) against NetworkLayout.e_eta (the reference engine's), sign of zero
    # included, on a network with both ends of an output, its plant end only, or its reference end only
    import struct

    from numba import njit

    from nqcs.compile.layout import pack_layout

    sig = {"both": ["yp[0]", "yr[0]", "yp[1]", "yr[1]"], "plant-only": ["yp[0]", "yp[1]", "uc[0]", "yr[1]"],
           "reference-only": ["yr[0]", "yr[1]", "yp[1]", "uc[0]"]}[ends]
    plant = nqcs.System.linear([[0.0, 1.0], [-2.0, -1.0]], [[0.0], [1.0]], np.eye(2))
    net = nqcs.Network("bus", [nqcs.Node("a", sig[:2]), nqcs.Node("b", sig[2:])], T=0.05, Delta=0.01)
    rest = [s for s in ["yp[0]", "yr[0]", "yp[1]", "yr[1]", "uc[0]"] if s not in sig]
    nets = [net] + ([nqcs.Network("rest", [nqcs.Node("r", rest)], T=0.05, Delta=0.01)] if rest else [])
    sysm = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, -1.0, 1.0, 1.0]]),
                                networks=nets)
    lay = sysm.layouts[0]
    e = np.array(values)
    got = njit(lambda e_, l_: nqcs.e_eta(e_, l_))(e, pack_layout(lay))
    want = lay.e_eta(e)
    bits = struct.Struct("<d").pack
    assert [bits(v) for v in got] == [bits(v) for v in want], (got, want)


def test_a_second_process_tries_no_piece_again(tmp_path):
    """What the trials found (a piece compiles and answers a number; a piece cannot be inlined) is remembered
    beside the cached kernel: a later process on the machine compiles no piece by itself again."""
    import subprocess
    import sys
    import uuid

    (tmp_path / "trialw.py").write_text(
        f"# {uuid.uuid4()}: a module of its own, so a kernel of its own\n"
        "import numba\nimport numpy as np\nimport nqcs\n\n\n"
        "def w(e, mu, m, kappa, b, layout):\n"
        "    ea = np.concatenate((nqcs.e_eta(e, layout), e[layout.uc]))\n"
        "    return 0.1 * np.sqrt(np.sum(ea * ea)) + np.sqrt(np.sum(mu * mu))\n\n\n"
        "def w_obj(e, mu, m, kappa, b, layout):\n"
        "    ea = np.concatenate((nqcs.e_eta(e, layout), e[layout.uc]))\n"
        "    with numba.objmode(s='float64'):\n"
        "        s = float(np.sum(ea * ea))\n"
        "    return 0.1 * np.sqrt(s) + np.sqrt(np.sum(mu * mu))\n")
    code = ("import sys, warnings\nwarnings.simplefilter('ignore')\nimport nqcs, trialw\n"
            "from nqcs.compile import pack\nfrom helpers import linear_loop\n"
            "calls = []\n"
            "for name in ('_trial', '_hook_trials'):\n"
            "    real = getattr(pack, name)\n"
            "    setattr(pack, name, lambda *a, _r=real, _n=name: calls.append(_n) or _r(*a))\n"
            "for fn in (trialw.w, trialw.w_obj):\n"
            "    s = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=fn))\n"
            "    r = nqcs.simulate(s, 1.0, xp0=[1.0, -0.5], xr0=[0.0, 0.0], engine='fast')\n"
            "    assert r.meta['engine'] == 'fast', r.meta['engine_info']\n"
            "    mod = sys.modules[r.meta['engine_info']['kernel_cache'].split('/')[-1][:-3]]\n"
            "    print(fn.__name__, int(r.transmissions.sum()), mod.u0.targetoptions.get('inline', 'never'))\n"
            "print('CALLS', len(calls))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), os.path.dirname(__file__),
                                                       os.environ.get("PYTHONPATH", "")]))
    outs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        outs.append(r.stdout.splitlines())
    first, second = outs
    assert first[:2] == second[:2] and first[0].endswith(" always") and first[1].endswith(" never")
    assert first[2] != "CALLS 0" and second[2] == "CALLS 0"


def test_a_users_own_type_error_reaches_the_caller_unchanged_in_both_engines():
    class MyTypeError(TypeError):
        pass

    def w(e, mu, m, kappa, b, layout):
        raise MyTypeError("trigger threshold must be a float")

    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=w))
    with pytest.raises(MyTypeError) as info:
        nqcs.simulate(sysm, 0.3, engine="reference", **KW)
    assert str(info.value) == "trigger threshold must be a float"


@pytest.mark.parametrize("ret", [None, "1.0", [1.0]])
def test_a_w_returning_no_number_is_named_with_its_network_and_time(ret):
    def w(e, mu, m, kappa, b, layout):
        return ret

    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=w))
    with pytest.raises(nqcs.errors.PieceReturnError, match=r"network 'net', t=[0-9.e-]+: trigger 'paper-etm': W "
                                                            r".*w returned .*; it must return one number"):
        nqcs.simulate(sysm, 0.3, engine="reference", **KW)


def test_an_njit_w_runs_in_both_engines_and_they_agree():
    import numba

    w = numba.njit(U.example_w)
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=w))
    fast = both(sysm, 1.0)
    assert fast.agrees_with(both(linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5,
                                                                   W=U.example_w)), 1.0))


def test_an_njit_w_calling_an_njit_helper_with_the_layout_runs_in_both_engines():
    import numba

    part = numba.njit(lambda e, layout: e[layout.uc])

    @numba.njit
    def w(e, mu, m, kappa, b, layout):
        ea = part(e, layout)
        return 0.1 * np.sqrt(np.sum(ea * ea)) + np.sqrt(np.sum(mu * mu)) + 0.01

    both(linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=w)), 1.0)
