"""The compiled engine against the reference engine: same events, same decisions, states to 1e-9."""
import glob
import json
import os
from dataclasses import dataclass

import numpy as np
import pytest

import nqcs
from nqcs.examples import robot_arms as ra
from helpers import ErrorThreshold, assert_same, linear_loop, linear_plant, pd_controller  # noqa: F401
from nqcs.triggers import Trigger

# W acts only through the ETM: the time-triggered cases run once
_ARMS_CASES = [(tr, rd) for tr in ("event", "time") for rd in (ra.W_READINGS if tr == "event" else ra.W_READINGS[:1])]


@pytest.mark.parametrize("protocol", ["rr", "tod"])
@pytest.mark.parametrize("trigger, w_reading", _ARMS_CASES)
@pytest.mark.parametrize("timing", ["constant", "uniform"])
def test_robot_arms_identical(protocol, trigger, timing, w_reading):
    case = ra.CASES[protocol]
    eps = case["T"] / 2 if timing == "uniform" else None
    frac = 0.5 if w_reading == "example-text" else 100.0    # the eq-33 W needs a large rho to skip in 2.5 s
    sysm = ra.build(protocol, trigger, T=case["T"], Delta=case["Delta"], rho_fraction=frac, allow_uncertified=True,
                    timing=timing, eps=eps, w_reading=w_reading)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, seed=11)
    fast = nqcs.simulate(sysm, 2.5, engine="fast", **kw)
    ref = nqcs.simulate(sysm, 2.5, engine="reference", **kw)
    assert_same(fast, ref)
    if trigger == "event":
        assert (~fast.event_transmitted[fast.event_kind == 0]).any()


@pytest.mark.parametrize("kw", [
    dict(protocol="rr", trigger="time", n_networks=1),
    dict(protocol="tod", trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5), n_networks=2,
         quantizer=nqcs.UniformQuantizer(0.3, 2.0), zoom=nqcs.Zoom(omega=0.9, zoom_out=2.0)),
    dict(protocol="rr", trigger=nqcs.PaperETM(gamma=0.5, rho=0.9, lambda_bar=0.9, W=nqcs.NormW(("p", "c", "f"))),
         node_layout="single", quantizer=nqcs.UniformQuantizer(0.1), zoom=nqcs.Zoom(omega=0.8, mu_min=0.05),
         tau0=0.03),
    dict(protocol="tod", trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5,
                                               W=nqcs.WeightedW(0.5, ("eta", "r", "f"))),
         n_networks=2, quantizer=nqcs.UniformQuantizer(0.3), zoom=nqcs.Zoom(omega=0.6)),
])
def test_linear_loops_identical(kw):
    sysm = linear_loop(T=0.05, Delta=0.02, eps=0.01, timing="uniform", amp=2.0, **kw)
    args = dict(xp0=[3.0, -1.0], xr0=[0.5, 0.0], seed=5)
    assert_same(nqcs.simulate(sysm, 3.0, engine="fast", **args), nqcs.simulate(sysm, 3.0, engine="reference", **args))


def pendulum(t, x, u, params):
    return np.array([x[1], -params["g"] * np.sin(x[0]) - params["d"] * x[1] + u[0]])


def first_state(t, x, u, params):
    return x[:1].copy()


def test_user_numpy_functions_are_compiled():
    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=1, dynamics=pendulum, output=first_state,
                        params={"g": 9.81, "d": 0.5}, name="pendulum")
    ctrl = nqcs.System.static_gain([[-4.0, 4.0]])
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.02, Delta=0.005,
                       protocol="tod")
    sysm = nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=[net])
    fast = nqcs.simulate(sysm, 3.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert fast.meta["engine"] == "fast"
    assert_same(fast, nqcs.simulate(sysm, 3.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine="reference"))
    # the shared disk cache of the kernel must not name the user's module (other processes could not load it)
    here = os.path.join(os.path.dirname(nqcs.__file__), "kernels", "__pycache__")
    for f in glob.glob(os.path.join(here, "*.nbi")):
        with open(f, "rb") as fh:
            assert b"test_fast" not in fh.read(), f


# which signals travel over the network decides which outputs the generic flow evaluates between events
# (nqcs.compile.pack.flow_needs; bits 1 y_p, 2 y_r, 4 u_c): every case runs the pendulum kernel of the test above
_LIVE_CASES = [
    ([("y", ["yp", "yr"]), ("u", ["uc"])], 0),        # everything held during flows
    ([("y", ["yp", "yr"])], 4),                        # u_c reaches the plant directly: the controller runs
    ([("y", ["yp"]), ("u", ["uc"])], 0),               # y_r direct, but nobody reads it between events
    ([("y", ["yp"])], 4 | 2),                          # u_c direct, so the controller needs the live y_r
    ([("u", ["uc"])], 0),                              # a static controller behind a networked u_c
]


@pytest.mark.parametrize("nodes, need", _LIVE_CASES)
def test_the_generic_flow_evaluates_exactly_the_live_signals(nodes, need):
    from nqcs.compile import compile_model
    from nqcs.compile.pack import flow_needs

    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=1, dynamics=pendulum, output=first_state,
                        params={"g": 9.81, "d": 0.5}, name="pendulum")
    ctrl = nqcs.System.static_gain([[-4.0, 4.0]])
    net = nqcs.Network("bus", [nqcs.Node(n, sig) for n, sig in nodes], T=0.02, Delta=0.005, protocol="tod")
    sysm = nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=[net])
    assert flow_needs(compile_model(sysm)) == need
    fast = nqcs.simulate(sysm, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert fast.meta["engine"] == "fast"
    assert_same(fast, nqcs.simulate(sysm, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine="reference"))


def test_a_dynamic_controller_reads_the_live_outputs_it_is_not_sent():
    from nqcs.compile import compile_model
    from nqcs.compile.pack import flow_needs

    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=1, dynamics=pendulum, output=first_state,
                        params={"g": 9.81, "d": 0.5}, name="pendulum")
    ctrl = nqcs.System.linear([[-1.0]], [[1.0, -1.0]], [[1.0]], [[-4.0, 4.0]], name="pi")
    for nodes, need in (([("y", ["yp"]), ("u", ["uc"])], 2), ([("y", ["yr"]), ("u", ["uc"])], 1),
                        ([("y", ["yp", "yr"]), ("u", ["uc"])], 0), ([("u", ["uc"])], 3), ([("y", ["yr"])], 5)):
        net = nqcs.Network("bus", [nqcs.Node(n, sig) for n, sig in nodes], T=0.02, Delta=0.005)
        assert flow_needs(compile_model(nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=[net]))) == need


def test_borrowed_values_read_the_same_data_and_leave_every_owner_as_it_was():
    import sys

    from numba import njit
    from numba.typed import Dict

    from nqcs.kernels._borrow import borrowed

    @njit
    def total(P, n):
        s = 0.0
        for _ in range(n):
            a, (b, d) = borrowed(P)
            s += a[1] + b[0, 1] + d["k"]
        return s

    a, b = np.arange(3.0), np.ones((2, 2))
    d = Dict()
    d["k"] = 2.0
    before = sys.getrefcount(a), sys.getrefcount(b)
    assert total((a, (b, d)), 1000) == 1000 * (1.0 + 1.0 + 2.0)
    assert total((a, (b, d)), 1000) == 4000.0            # the dict survived the copies that took one owner each
    assert (sys.getrefcount(a), sys.getrefcount(b)) == before
    assert d["k"] == 2.0 and a.tolist() == [0.0, 1.0, 2.0]


def weird(t, x, u, params):
    return np.array([float(json.dumps(1.0)), -x[1]])


def test_uncompilable_function_falls_back_with_the_reason():
    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=weird, output=lambda t, x, u, p: x.copy(),
                        name="weird")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp"])], T=0.05)
    sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(), networks=[net])
    with pytest.warns(nqcs.FallbackWarning, match=r"plant 'weird' dynamics: numba cannot compile 'weird'"):
        res = nqcs.simulate(sysm, 0.5, xp0=[0.0, 1.0], xr0=[0.0, 0.0])
    assert res.meta["engine"] == "reference" and res.success


@dataclass(frozen=True)
class JsonTrigger(Trigger):
    threshold: float

    def evaluate(self, z, e, mu, m, kappa, layout):
        return float(json.dumps(self.threshold))


@dataclass(frozen=True)
class DictTrigger(Trigger):
    table: dict

    def evaluate(self, z, e, mu, m, kappa, layout):
        return 1.0


def test_user_components_and_methods_fall_back_with_the_reason():
    with pytest.warns(nqcs.FallbackWarning, match=r"network 'net': trigger JsonTrigger: numba cannot compile "
                                                  r"JsonTrigger.evaluate: .*json"):
        r = nqcs.simulate(linear_loop(trigger=JsonTrigger(0.1)), 0.5, xp0=[1, 0], xr0=[0, 0], engine="fast")
    assert r.meta["engine"] == "reference" and r.success
    with pytest.warns(nqcs.FallbackWarning, match=r"field table = \{'a': 1\} cannot be passed to compiled code"):
        r = nqcs.simulate(linear_loop(trigger=DictTrigger({"a": 1})), 0.5, xp0=[1, 0], xr0=[0, 0], engine="fast")
    assert r.meta["engine"] == "reference"
    with pytest.warns(nqcs.FallbackWarning, match="runs method='rk4' and 'rk45'; method='dop853' runs in the reference"):
        nqcs.simulate(linear_loop(), 0.2, xp0=[1, 0], xr0=[0, 0], engine="fast", method="dop853")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = nqcs.simulate(linear_loop(), 0.2, xp0=[1, 0], xr0=[0, 0], method="dop853")   # auto: no warning
    assert r.meta["engine"] == "reference"
    with pytest.raises(ValueError, match=r"unknown engine 'gpu'; valid: \['auto', 'fast', 'reference'\]"):
        nqcs.simulate(linear_loop(), 0.2, xp0=[1, 0], xr0=[0, 0], engine="gpu")


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_storage_modes(engine):
    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, engine=engine)
    full = nqcs.simulate(sysm, 1.0, **kw)
    ev = nqcs.simulate(sysm, 1.0, store="events", **kw)
    dec = nqcs.simulate(sysm, 1.0, store=7, **kw)
    assert ev.t.size == 2 and ev.t[-1] == 1.0
    assert np.array_equal(ev.x_p[-1], full.x_p[-1]) and np.array_equal(ev.event_t, full.event_t)
    assert np.array_equal(dec.t[:-1], full.t[::7][: dec.t.size - 1]) and dec.t[-1] == full.t[-1]
    for r in (ev, dec):
        assert r.meta["max_tracking_error"] == full.meta["max_tracking_error"]
        assert np.array_equal(r.transmissions, full.transmissions)
    assert full.meta["max_tracking_error"] == pytest.approx(full.tracking_error_norm().max(), rel=1e-15)
    with pytest.raises(ValueError, match="store='some'"):
        nqcs.simulate(sysm, 1.0, store="some", **kw)


def test_fast_divergence_matches_reference():
    unstable = nqcs.System.linear([[0.0, 1.0], [10.0, 0.0]], [[0.0], [1.0]], np.eye(2), name="unstable")
    net = nqcs.Network("net", [nqcs.Node("y", ("yp",))], T=0.05)
    sysm = nqcs.NetworkedSystem(plant=unstable, controller=pd_controller((0.0, 0.0)), networks=[net])
    kw = dict(xp0=[1.0, 0.0], xr0=[0.0, 0.0], max_norm=1e3)
    fast = nqcs.simulate(sysm, 20.0, engine="fast", **kw)
    assert fast.status == "diverged" and "x_p.x" in fast.message
    assert_same(fast, nqcs.simulate(sysm, 20.0, engine="reference", **kw))


def test_batch_table_matches_single_runs():
    sysm = ra.build("tod", "event", T=0.014, Delta=0.0025, timing="uniform", eps=0.007, rho_fraction=100.0,
                    allow_uncertified=True)
    rng = np.random.default_rng(1)
    xp = rng.normal(scale=0.3, size=(6, 4))
    df = nqcs.simulate_batch(sysm, 2.0, xp0=xp, xr0=ra.XR0, seeds=[3, 1, 4, 1, 5, 9], workers=2, chunksize=2)
    assert list(df["run"]) == list(range(6)) and set(df["status"]) == {"success"}
    for k in (0, 3, 5):
        r = nqcs.simulate(sysm, 2.0, xp0=xp[k], xr0=ra.XR0, seed=int(df.loc[k, "seed"]))
        assert df.loc[k, "transmissions[arm1]"] == r.transmissions[0]
        assert df.loc[k, "samples[arm2]"] == r.samples[1]
        assert df.loc[k, "final_tracking_error"] == pytest.approx(r.tracking_error_norm()[-1], rel=1e-12)
        assert df.loc[k, "max_tracking_error"] == pytest.approx(r.tracking_error_norm().max(), rel=1e-12)


def test_batch_over_parameters_and_its_errors():
    df = nqcs.simulate_batch(ra.build, 1.0, xp0=ra.XP0, xr0=ra.XR0, workers=1,
                             params=[dict(protocol="rr", trigger="event", T=0.01, Delta=0.0015, rho_fraction=f,
                                          allow_uncertified=True) for f in (0.5, 100.0)])
    assert list(df["rho_fraction"]) == [0.5, 100.0]
    assert df.loc[1, "transmissions[arm1]"] < df.loc[0, "transmissions[arm1]"]
    sysm = ra.build("rr", "time", T=0.01, Delta=0.0)
    with pytest.raises(ValueError, match=r"disagree on the number of runs: \[2, 3\]"):
        nqcs.simulate_batch(sysm, 1.0, xp0=np.zeros((3, 4)), xr0=ra.XR0, seeds=[1, 2])
    with pytest.raises(ValueError, match="say how many runs"):
        nqcs.simulate_batch(sysm, 1.0, xp0=ra.XP0, xr0=ra.XR0)
    with pytest.raises(ValueError, match="params needs a builder"):
        nqcs.simulate_batch(sysm, 1.0, xp0=ra.XP0, xr0=ra.XR0, params=[{}])


def test_linear_family_with_a_dynamic_controller():
    """Every piece linear: the fused linear flow map (cached on disk), against the reference engine."""
    import sys

    from nqcs.compile import compile_model, pack
    from nqcs.kernels import _nbfuncs

    ctrl = nqcs.System.linear([[-1.0]], [[1.0, 0.0, -1.0, 0.0]], [[-2.0]], [[-1.0, -1.0, 1.0, 1.0]], name="pi")
    nets = [nqcs.Network("s", [nqcs.Node("y1", ["yp[0]", "yr[0]"]), nqcs.Node("y2", ["yp[1]"])], T=0.04,
                         Delta=0.01, protocol="tod", trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5)),
            nqcs.Network("a", [nqcs.Node("u", ["uc"], nqcs.UniformQuantizer(0.05), nqcs.Zoom(omega=0.99))],
                         T=0.03, Delta=0.0)]
    sysm = nqcs.NetworkedSystem(plant=linear_plant(), controller=ctrl, networks=nets,
                                feedforward=nqcs.System.static_gain([[0.0, 0.0]]))
    pk = pack.prepare(compile_model(sysm))[3]
    assert sys.modules[pk["kernel"].__module__]._frhs is _nbfuncs.linear_rhs and pk["kernel_cache"].startswith("cached")
    kw = dict(xp0=[1.0, -1.0], xr0=[0.2, 0.1], xc0=[0.3])
    assert_same(nqcs.simulate(sysm, 4.0, engine="fast", **kw), nqcs.simulate(sysm, 4.0, engine="reference", **kw))


def _two_processes(code, tmp_path):
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"), NQCS_CACHE_DIR=str(tmp_path / "nqcs"),
               NUMBA_DEBUG_CACHE="1", PYTHONPATH=os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    out = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        out.append(r.stdout)
    return out


def test_compiled_kernels_are_loaded_from_the_disk_cache_by_a_new_process(tmp_path):
    code = ("import nqcs\nfrom nqcs.examples import robot_arms as ra\n"
            "s = ra.build('rr', 'event', T=0.01, Delta=0.0015)\n"
            "r = nqcs.simulate(s, 0.2, xp0=ra.XP0, xr0=ra.XR0, engine='fast')\nassert r.meta['engine'] == 'fast'\n"
            "print('INFO', r.meta['engine_info'])\n"
            "from nqcs.kernels import fast\nprint('RK45', len(fast.rk45.overloads))\n")
    first, second = _two_processes(code, tmp_path)
    # an RK4 run compiles the module's RK4 kernel only: the Dormand-Prince flow is pruned from it before typing
    assert "RK45 0" in first
    # the fused arms kernel is generated in nqcs's cache folder (nqcs.kernels.generated) and saved by numba
    assert "data saved" in first and "nqcs_kernel_" in first
    loaded = [ln for ln in second.splitlines() if "data loaded" in ln]
    assert any("nqcs_kernel_" in ln for ln in loaded)
    assert not [ln for ln in second.splitlines() if "data saved" in ln]     # nothing compiled again
    assert "'kernel_compiled_now': False" in second


def test_a_kernel_for_user_functions_is_compiled_once_per_machine(tmp_path):
    (tmp_path / "userpend.py").write_text(
        "import math\nimport numpy as np\n\n\n"
        "def f(t, x, u, p):\n    return np.array([x[1], p['g'] * math.sin(x[0]) - 0.1 * x[1] + u[0]])\n\n\n"
        "def h(t, x, u, p):\n    return np.array([x[0], x[1]])\n")
    code = ("import nqcs, userpend\n"
            "plant = nqcs.System(2, 1, 2, dynamics=userpend.f, output=userpend.h, params={'g': 9.81})\n"
            "ctrl = nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]])\n"
            "net = nqcs.Network('n', [nqcs.Node('p', ['yp[0]', 'yr[0]']), nqcs.Node('v', ['yp[1]', 'yr[1]'])], T=0.01)\n"
            "s = nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=[net])\n"
            "r = nqcs.simulate(s, 0.5, xp0=[0.5, 0.0], xr0=[0.0, 0.0], engine='fast')\n"
            "assert r.meta['engine'] == 'fast'\nprint('INFO', r.meta['engine_info'])\n"
            "from nqcs.kernels.generated import indirect_module\nk = indirect_module().kernel_lean\n"
            "print('SHARED', sum(k.stats.cache_misses.values()), sum(k.stats.cache_hits.values()))\n")
    first, second = _two_processes(code, tmp_path)
    assert "'kernel_compiled_now': True" in first and "cached:" in first
    if (os.cpu_count() or 1) >= 2:        # the shared kernel compiled in a helper process, loaded here from disk
        assert "SHARED 0 1" in first
    assert "'kernel_compiled_now': False" in second
    assert not [ln for ln in second.splitlines() if "data saved" in ln]     # the second process compiled nothing
    assert list((tmp_path / "nqcs" / "kernels").glob("nqcs_kernel_*.py"))


def test_a_user_module_edited_and_reloaded_gets_a_new_kernel_key(tmp_path, monkeypatch):
    import importlib
    import os
    import sys

    from nqcs.kernels import generated

    (tmp_path / "usermod_hash.py").write_text("G = 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("usermod_hash")
    try:
        before = generated._source_hash(["usermod_hash"])
        assert generated._source_hash(["usermod_hash"]) == before            # unchanged: the same key
        (tmp_path / "usermod_hash.py").write_text("G = 2.0\n")
        st = os.stat(tmp_path / "usermod_hash.py")
        os.utime(tmp_path / "usermod_hash.py", ns=(st.st_atime_ns, st.st_mtime_ns + 10 ** 9))
        importlib.reload(mod)
        after = generated._source_hash(["usermod_hash"])
        assert after != before and generated._source_hash([]) not in (before, after)
    finally:
        sys.modules.pop("usermod_hash", None)


def test_functions_not_importable_from_another_process_run_in_the_per_process_kernel():
    from nqcs.compile import compile_model, pack

    def local_f(t, x, u, p):
        return np.array([-x[0] + u[0]])

    plant = nqcs.System(1, 1, 1, dynamics=local_f, output=nqcs.LinearMap(np.eye(1), np.zeros((1, 1))))
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, 1.0]]),
                             networks=[nqcs.Network("n", [nqcs.Node("y", ["yp", "yr"])], T=0.01)])
    pk = pack.prepare(compile_model(s))[3]
    assert "per process" in pk["kernel_cache"] and "not importable" in pk["kernel_cache"]
    # the model's flow functions are built in memory, never written; the kernel they are called from is shared
    assert pk["kernel"].rhs.py_func.__module__.startswith("nqcs_kernel_pp")
    r = nqcs.simulate(s, 0.5, xp0=[1.0], xr0=[0.0], engine="fast")
    assert r.meta["engine"] == "fast" and "per process" in r.meta["engine_info"]["kernel_cache"]


def shrinking(t, x, u, params):
    if t > 0.1:
        return np.array([x[1]])                    # one value where two are due, after t = 0.1
    return np.array([x[1], -x[0] + u[0]])


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_function_whose_output_length_changes_during_the_run_is_an_error(engine):
    """The compiled engine must not read past a short array: an error naming the function, in both engines."""
    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=shrinking, output=first_state_pair,
                        name="shrinking")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05)
    sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(), networks=[net])
    with pytest.raises(ValueError, match=r"'shrinking': dynamics\(t, x, u, params\) returned"):
        nqcs.simulate(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine=engine)


def first_state_pair(t, x, u, params):
    return x.copy()


def test_exact_initial_holds_are_exact_in_both_engines():
    """zhat0='exact': e(0,0) = 0 to the bit in each engine, so a TOD tie at t = 0 is a tie in both."""
    sysm = ra.build("tod", "time", T=0.014, Delta=0.0025)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0)
    fast = nqcs.simulate(sysm, 0.3, engine="fast", **kw)
    ref = nqcs.simulate(sysm, 0.3, engine="reference", **kw)
    assert np.all(fast.e[0] == 0.0) and np.all(ref.e[0] == 0.0)
    assert_same(fast, ref)


def nan_output(t, x, u, params):
    return np.array([x[0], np.nan if t > 0.2 else x[1]])


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_nan_signal_at_a_sampling_instant_is_an_error_in_both_engines(engine):
    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=pendulum, output=nan_output,
                        params={"g": 9.81, "d": 0.5}, name="nan-sensor")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05, protocol="tod")
    sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(), networks=[net],
                                reference=nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=pendulum,
                                                      output=first_state_pair, params={"g": 9.81, "d": 0.5}))
    with pytest.raises(ValueError, match=r"network 'bus': a signal it carries is not finite at the sampling "
                                         r"instant t=0\.25"):
        nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], engine=engine)


def test_a_trigger_returning_nan_is_an_error_naming_it_and_the_time():
    etm = nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=lambda e, mu, m, k, b, lay: float("nan"))
    with pytest.raises(ValueError, match=r"network 'net': trigger PaperETM returned Gamma = NaN at the sampling "
                                         r"instant t=0\.05"):
        nqcs.simulate(linear_loop(trigger=etm), 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])


def list_dynamics(t, x, u, params):
    return [x[1], -2.0 * x[0] - x[1] + u[0]]


def test_a_function_numba_cannot_type_falls_back_with_the_reason():
    plant = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=list_dynamics, output=first_state_pair,
                        name="lists")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05)
    sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(), networks=[net])
    with pytest.warns(nqcs.FallbackWarning, match=r"'list_dynamics' returns list; the compiled engine needs a 1-d"):
        res = nqcs.simulate(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    assert res.success and res.meta["engine"] == "reference"


def test_a_trigger_returning_an_array_is_a_type_error_naming_it():
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class ArrayTrigger(nqcs.Trigger):
        def evaluate(self, z, e, mu, m, kappa, layout):
            return np.array([np.nan, 1.0])

    with pytest.raises(TypeError, match=r"network 'net': trigger ArrayTrigger returned .* evaluate must return one"):
        nqcs.simulate(linear_loop(trigger=ArrayTrigger()), 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0])


def test_a_long_compiled_run_reports_progress_while_it_runs():
    s = linear_loop(T=0.002, Delta=0.0)
    nqcs.simulate(s, 0.1, xp0=[1, 0], xr0=[0, 0], engine="fast")           # compile outside the measured run
    seen = []
    r = nqcs.simulate(s, 60.0, xp0=[1, 0], xr0=[0, 0], engine="fast", store="events", progress=seen.append,
                      max_step=2e-4)
    assert r.meta["engine"] == "fast" and r.success
    # at least one report from the running kernel (about every 0.2 s) before the final one at t_final
    assert len(seen) >= 2 and seen[-1] == 60.0 and all(a < b for a, b in zip(seen, seen[1:]))
    assert 0 < seen[0] < 60.0


def test_memo_sin_is_math_sin_bit_for_bit_whatever_it_saw_before():
    # the fused flows' memo (nqcs.kernels.fast.memo_sin, FLOW_MEMO): a remembered sine is returned only for the
    # same argument, sign of zero included; a NaN never matches. Checked against math.sin, bit for bit, over
    # sequences that repeat arguments, alternate them and mix -0.0 with 0.0
    import math
    import struct

    from hypothesis import given, settings
    from hypothesis import strategies as st

    from nqcs.kernels.fast import memo_sin
    from numba import njit

    @njit
    def run(args, slot):
        cin = np.full(6, np.nan)
        out = np.empty(args.size)
        for k in range(args.size):
            out[k] = memo_sin(cin, 2 * slot[k], args[k])
        return out

    bits = struct.Struct("<d").pack
    pool = [0.0, -0.0, math.nan, 1.0, -1.0, 1e-300, 3.0, math.pi, 1e300, math.inf]

    @settings(max_examples=200, deadline=None)
    @given(st.lists(st.tuples(st.one_of(st.sampled_from(pool), st.floats(allow_nan=True)),
                              st.integers(0, 2)), min_size=1, max_size=30))
    def check(seq):
        args = np.array([a for a, _ in seq])
        slot = np.array([s for _, s in seq], np.int64)
        got = run(args, slot)
        for a, g in zip(args, got):
            want = math.sin(a) if math.isfinite(a) else math.nan
            assert (math.isnan(g) and math.isnan(want)) or bits(g) == bits(want), (a, g, want)

    check()
