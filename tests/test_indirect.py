"""The shared kernel for models of user functions (nqcs.kernels.indirect): the flow through a pointer.

A model whose flow is made of user functions and whose pieces are nqcs's own runs in one kernel
compiled once per machine; each model compiles only its two small flow functions. Checked here:
the answers (against the fused robot-arm twin and the reference engine), that models of different
sizes share the one compiled kernel, that new parameter values need no compile, and the packing of
parameters into one float vector.
"""
from __future__ import annotations

import dataclasses
import math
import os
from collections import namedtuple
from pathlib import Path

import numpy as np

import nqcs
from helpers import assert_same
from nqcs.compile import compile_model, pack
from nqcs.examples import robot_arms as ra
from nqcs.kernels.generated import blob_params, blob_pieces, indirect_module
from nqcs.kernels.indirect import IndirectKernel


# -- the robot arms (Section V) as a user writes them, independent of nqcs.examples.robot_arms._twins --------
def arms_f(t, x, u, p):
    a, b, c = p["a"], p["b"], p["c"]
    dq1, dq2 = x[0] - x[2], x[1] - x[3]
    return np.array([x[1], -a[0] * math.sin(x[0]) + b[0, 0] * dq1 + b[0, 1] * dq2 + c[0] * u[0],
                     x[3], -a[1] * math.sin(x[2]) + b[1, 0] * dq1 + b[1, 1] * dq2 + c[1] * u[1]])


def arms_h(t, x, u, p):
    return x.copy()


def arms_ctrl(t, x, u, p):
    a, c = p["a"], p["c"]
    out = np.empty(2)
    for i in range(2):
        p1, p2, r1, r2 = u[2 * i], u[2 * i + 1], u[4 + 2 * i], u[5 + 2 * i]
        out[i] = (a[i] * (math.sin(p1) - math.sin(r1)) - (p1 - r1) - (p2 - r2)) / c[i]
    return out


def arms_ff(t, x, u, p):
    v = p["amp"] * math.sin(p["freq"] * t)
    return np.array([v, v])


def user_arms(sysm):
    pr = ra.Params()
    params = {"a": np.array(pr.a), "b": np.array(pr.b), "c": np.array(pr.c), "amp": pr.uf_amplitude,
              "freq": pr.uf_frequency, "label": "arms", "linear": False}
    plant = nqcs.System(4, 2, 4, dynamics=arms_f, output=arms_h, params=params, name="arms (user)")
    ctrl = nqcs.System(0, 8, 2, output=arms_ctrl, params=params, name="controller (user)")
    ff = nqcs.System(0, 4, 2, output=arms_ff, params=params, name="feedforward (user)")
    return nqcs.NetworkedSystem(plant=plant, controller=ctrl, networks=sysm.networks, feedforward=ff)


def pend_f(t, x, u, p):
    return np.array([x[1], p["g"] * math.sin(x[0]) - 0.1 * x[1] + u[0]])


def pend_h(t, x, u, p):
    return np.array([x[0], x[1]])


def pendulum(g):
    plant = nqcs.System(2, 1, 2, dynamics=pend_f, output=pend_h, params={"g": g})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01,
                       trigger=nqcs.PaperETM(gamma=4.0, rho=0.5, lambda_bar=0.5))
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                                networks=[net])


def _kernel(sysm):
    return pack.prepare(compile_model(sysm))[3]["kernel"]


def test_the_arms_written_as_user_functions_run_in_the_shared_kernel_and_equal_the_fused_twin():
    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015, w_reading="eq-33")
    user = user_arms(sysm)
    assert isinstance(_kernel(user), IndirectKernel)
    assert not isinstance(_kernel(sysm), IndirectKernel)          # the example keeps its fused flow map
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, max_step=1e-3)
    fused = nqcs.simulate(sysm, 2.0, engine="fast", **kw)
    got = nqcs.simulate(user, 2.0, engine="fast", **kw)
    assert got.transmissions.tolist() == fused.transmissions.tolist() and got.transmissions.sum() > 0
    assert np.array_equal(got.event_transmitted, fused.event_transmitted)
    np.testing.assert_allclose(got.x_p, fused.x_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.z, fused.z, rtol=0, atol=1e-12)
    assert_same(got, nqcs.simulate(user, 2.0, engine="reference", **kw))


def test_models_of_different_sizes_share_one_compiled_kernel():
    sysm = ra.build("tod", "event", T=0.01, Delta=0.001, w_reading="eq-33")
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, max_step=1e-3)
    a = nqcs.simulate(user_arms(sysm), 1.0, engine="fast", **kw)                    # 8 states, 2 networks
    b = nqcs.simulate(pendulum(9.81), 1.0, xp0=[0.5, 0.0], xr0=[0.0, 0.0], engine="fast")   # 2 states, 1 network
    assert _kernel(pendulum(9.81)).entry == "kernel_lean"
    kern = indirect_module().kernel_lean                           # no user pieces: their branches pruned
    assert len(kern.overloads) == 1                                # one signature: both ran in the same code
    assert a.meta["engine"] == b.meta["engine"] == "fast"
    assert_same(b, nqcs.simulate(pendulum(9.81), 1.0, xp0=[0.5, 0.0], xr0=[0.0, 0.0], engine="reference"))


def test_user_pieces_of_every_kind_run_in_the_same_shared_kernel():
    import dataclasses

    import user_pieces as U
    from helpers import linear_loop

    kw = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0])
    zoom = nqcs.Zoom(mu0=1.0, omega=0.995)
    models = [linear_loop(protocol=U.LeastRecent(), trigger=U.EnergyTrigger(0.01)),            # array state
              linear_loop(protocol=U.SampleCycle(), quantizer=U.GridQuantizer(0.05), zoom=zoom),  # int state
              linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5, W=U.example_w,
                                                phi=U.tracking_phi))]
    base = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5))
    for m in models:
        assert isinstance(_kernel(m), IndirectKernel) and _kernel(m).entry == "kernel"    # the hooks' branches kept
        assert_same(nqcs.simulate(m, 2.0, engine="fast", **kw), nqcs.simulate(m, 2.0, engine="reference", **kw))
    assert len(indirect_module().kernel.overloads) == 1
    # a user W equal to WeightedW gives the built-in's decisions (the hook's self and layout are rebuilt right)
    w = nqcs.WeightedW(0.1)
    built = nqcs.simulate(dataclasses.replace(base, networks=[dataclasses.replace(
        base.networks[0], trigger=dataclasses.replace(base.networks[0].trigger, W=w))]), 2.0, engine="fast", **kw)
    user = nqcs.simulate(models[2], 2.0, engine="fast", **kw)
    assert np.array_equal(user.event_transmitted, built.event_transmitted)
    assert 0 < user.event_transmitted[user.event_kind == 0].sum() < (user.event_kind == 0).sum()


def test_a_fused_flow_with_a_user_piece_keeps_its_inlined_kernel():
    import dataclasses

    import user_pieces as U

    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015, w_reading="eq-33")
    nets = [dataclasses.replace(n, trigger=dataclasses.replace(n.trigger, W=U.example_w)) for n in sysm.networks]
    assert not isinstance(_kernel(dataclasses.replace(sysm, networks=nets)), IndirectKernel)


def test_new_parameter_values_run_without_a_compile():
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    first = nqcs.simulate(pendulum(9.81), 1.0, engine="fast", **kw)
    k2 = _kernel(pendulum(3.0))
    before = k2.compile_count()
    second = nqcs.simulate(pendulum(3.0), 1.0, engine="fast", **kw)
    assert not second.meta["engine_info"]["kernel_compiled_now"] and k2.compile_count() == before
    assert len(k2.rhs.overloads) == 1
    assert not np.allclose(first.x_p[-1], second.x_p[-1])              # the new g is the one simulated
    assert_same(second, nqcs.simulate(pendulum(3.0), 1.0, engine="reference", **kw))


def test_parameters_are_packed_into_one_float_vector_and_rebuilt_by_the_text():
    from nqcs.compile.params import params_tuple

    pt = params_tuple({"g": 2, "M": np.arange(6.0).reshape(2, 3), "flag": True, "name": "x", "v": [1.0, 2.0]})
    B, exprs = blob_params((pt, (np.zeros(0),), (np.eye(2), np.ones((2, 1)))))
    assert B.tolist() == [2.0, 0, 1, 2, 3, 4, 5, 1.0, 2.0, 1, 0, 0, 1, 1, 1]
    assert exprs[0] == f"_pr.{type(pt).__name__}(B[0], B[1:7].reshape((2, 3)), True, 'x', B[7:9])"
    assert exprs[1] == "(B[9:9],)"
    assert exprs[2] == "(B[9:13].reshape((2, 2)), B[13:15].reshape((2, 1)))"
    ns = {"B": B, "_pr": __import__("nqcs.compile.params", fromlist=["x"])}
    rebuilt = eval(exprs[0], ns)                                      # noqa: S307 - the text nqcs writes
    assert rebuilt.f0 == 2.0 and rebuilt.f1.tolist() == pt.f1.tolist() and rebuilt.f4.tolist() == [1.0, 2.0]
    # what one float vector cannot hold: the model keeps a kernel of its own
    assert blob_params(({"g": 1.0},)) is None                          # a typed dict (computed keys)
    assert blob_params(((np.arange(3),),)) is None                     # an integer array
    assert blob_params((namedtuple("Other", "a")(1.0),)) is None       # a tuple class nqcs did not make


def test_the_pieces_fields_and_layouts_are_packed_into_two_vectors():
    from nqcs.compile.layout import FIELDS, pack_layout
    from nqcs.compile.pieces import Piece, self_tuple

    import user_pieces as U

    sysm = pendulum(9.81)
    lay = pack_layout(sysm.layouts[0])
    q = Piece("quant", 1, "q", U.GridQuantizer.quantize, self_tuple(U.GridQuantizer(0.05, m=3.0), "q"))
    w = Piece("w", 0, "w", U.example_w, None, lay)
    (HB, HI), text = blob_pieces([q, w])
    assert HB.tolist() == [0.05, 3.0]                                  # GridQuantizer's step and m
    assert HI.tolist() == np.concatenate([getattr(lay, f) for f in FIELDS]).tolist()
    src = "\n".join(text)
    assert f"return _pc.{type(q.self_value).__name__}(HB[0], HB[1])" in src
    assert "def _l1(HP):" in src and "_lay.PackedLayout(HI[0:" in src and "def _s1" not in src

    @dataclasses.dataclass(frozen=True)
    class Flags(nqcs.Trigger):
        on: np.ndarray

        def evaluate(self, z, e, mu, m, kappa, layout):
            return 1.0

    bad = Piece("gamma", 0, "g", Flags.evaluate, self_tuple(Flags(np.array([True, False])), "g"), lay)
    assert blob_pieces([bad]) is None                                  # a bool array: a kernel of its own


# -- found by the adversarial review of the shared kernel: each failed before its fix ---------------------------
def _pend_module(tmp_path, name, damping):
    (tmp_path / f"{name}.py").write_text(
        "import math\nimport numpy as np\n\nDAMP = " + repr(damping) + "\n\n\n"
        "def f(t, x, u, p):\n    return np.array([x[1], p['g'] * math.sin(x[0]) - DAMP * x[1] + u[0]])\n\n\n"
        "def h(t, x, u, p):\n    return np.array([x[0], x[1]])\n")


def _pend_of(mod):
    plant = nqcs.System(2, 1, 2, dynamics=mod.f, output=mod.h, params={"g": 9.81})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01)
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                                networks=[net])


def test_a_module_edited_on_disk_after_its_import_never_serves_a_later_process_stale_code(tmp_path):
    import subprocess
    import sys

    code = ("import sys, pathlib, numpy as np, nqcs\nsys.path.insert(0, {d!r})\n"
            "if sys.argv[1] == 'first':\n"
            "    import upoison\n"
            "    pathlib.Path({d!r}, 'upoison.py').write_text(pathlib.Path({d!r}, 'edited.txt').read_text())\n"
            "else:\n    import upoison\n"
            "from test_indirect import _pend_of\n"
            "kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])\n"
            "a = nqcs.simulate(_pend_of(upoison), 1.0, engine='fast', **kw)\n"
            "b = nqcs.simulate(_pend_of(upoison), 1.0, engine='reference', **kw)\n"
            "print(upoison.DAMP, float(np.abs(a.x_p - b.x_p).max()))\n").format(d=str(tmp_path))
    _pend_module(tmp_path, "upoison", 0.9)
    (tmp_path / "edited.txt").write_text((tmp_path / "upoison.py").read_text())
    _pend_module(tmp_path, "upoison", 0.1)
    tests = str(Path(__file__).parent)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]))
    out = [subprocess.run([sys.executable, "-c", code, arg], env=env, capture_output=True, text=True, timeout=600,
                          check=True).stdout.split() for arg in ("first", "second")]
    # the first process ran the 0.1 it had imported while the file already said 0.9; the second runs the 0.9
    assert out[0][0] == "0.1" and out[1][0] == "0.9"
    assert float(out[0][1]) < 1e-9 and float(out[1][1]) < 1e-9           # each equal to the reference engine


def test_a_changed_module_global_is_compiled_anew(tmp_path, monkeypatch):
    import importlib

    _pend_module(tmp_path, "uglobal_ind", 0.1)
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("uglobal_ind")
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    first = nqcs.simulate(_pend_of(mod), 1.0, engine="fast", **kw)
    mod.DAMP = 0.9                                  # numba freezes globals: the key must change with the value
    second = nqcs.simulate(_pend_of(mod), 1.0, engine="fast", **kw)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(_pend_of(mod), 1.0, engine="reference", **kw))


@dataclasses.dataclass(frozen=True)
class EveryOther(nqcs.Trigger):
    """Keeps a counter in an array field (state where it does not belong, but a user may write it)."""

    cnt: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(1))

    def evaluate(self, z, e, mu, m, kappa, layout):
        self.cnt[0] += 1.0
        return 1.0 if self.cnt[0] % 2.0 == 1.0 else -1.0


def test_a_piece_writing_its_own_field_starts_every_compiled_run_from_the_prepared_fields():
    from helpers import linear_loop

    kw = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0])
    trig = EveryOther()
    fast = nqcs.simulate(linear_loop(trigger=trig), 0.3, engine="fast", **kw)
    again = nqcs.simulate(linear_loop(trigger=trig), 0.3, engine="fast", **kw)
    assert trig.cnt[0] == 0.0                                   # compiled code never writes into the user's object
    ref = nqcs.simulate(linear_loop(trigger=EveryOther()), 0.3, engine="reference", **kw)
    tx = fast.event_transmitted[fast.event_kind == 0]
    assert tx.tolist()[:4] == [True, False, True, False]        # the first call counts 1: transmit
    assert np.array_equal(fast.event_transmitted, ref.event_transmitted)
    assert np.array_equal(again.event_transmitted, fast.event_transmitted)


def test_a_piece_writing_its_own_field_on_the_fused_arms_flow_starts_every_run_afresh():
    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015, w_reading="eq-33")
    trig = EveryOther()
    s = dataclasses.replace(sysm, networks=[dataclasses.replace(n, trigger=trig) for n in sysm.networks])
    assert not isinstance(_kernel(s), IndirectKernel)           # the fused flow's own kernel (HP of named tuples)
    kw = dict(xp0=ra.XP0, xr0=ra.XR0, max_step=1e-3, store="events")
    fast = nqcs.simulate(s, 0.1, engine="fast", **kw)
    again = nqcs.simulate(s, 0.1, engine="fast", **kw)
    assert trig.cnt[0] == 0.0
    ref = nqcs.simulate(dataclasses.replace(sysm, networks=[dataclasses.replace(n, trigger=EveryOther())
                                                            for n in sysm.networks]), 0.1, engine="reference", **kw)
    assert np.array_equal(fast.event_transmitted, ref.event_transmitted)
    assert np.array_equal(again.event_transmitted, fast.event_transmitted)


@dataclasses.dataclass(frozen=True)
class SeededTrigger(nqcs.Trigger):
    threshold: float
    seed: int

    def evaluate(self, z, e, mu, m, kappa, layout):
        return float(e @ e) - self.threshold


def test_an_integer_field_beyond_int64_falls_back_naming_it():
    import pytest

    from helpers import linear_loop

    with pytest.warns(nqcs.FallbackWarning, match="field seed = 9223372036854775808 does not fit a 64-bit"):
        r = nqcs.simulate(linear_loop(trigger=SeededTrigger(0.02, 2 ** 63)), 0.3, xp0=[1.0, -0.5], xr0=[0.0, 0.0])
    assert r.meta["engine"] == "reference"


def test_a_batch_after_its_params_changed_in_place_runs_the_new_values():
    P = {"g": 9.81}
    plant = nqcs.System(2, 1, 2, dynamics=pend_f, output=pend_h, params=P)
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01)
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                             networks=[net])
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0], n_runs=1, workers=1)
    before = nqcs.simulate_batch(s, 1.0, engine="fast", **kw)["final_tracking_error"].iloc[0]
    P["g"] = 3.0
    after = nqcs.simulate_batch(s, 1.0, engine="fast", **kw)["final_tracking_error"].iloc[0]
    direct = nqcs.simulate(s, 1.0, engine="reference", xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert after != before and after == pytest_approx(float(np.linalg.norm(direct.eta[-1])))


def pytest_approx(v):
    import pytest

    return pytest.approx(v, rel=1e-9, abs=1e-12)


def test_a_zero_dimensional_array_parameter_is_its_number():
    plant = nqcs.System(2, 1, 2, dynamics=pend_f, output=pend_h, params={"g": np.array(9.81)})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01)
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                             networks=[net])
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert isinstance(_kernel(s), IndirectKernel)
    assert_same(nqcs.simulate(s, 1.0, engine="fast", **kw), nqcs.simulate(s, 1.0, engine="reference", **kw))


def test_a_model_compiled_for_this_process_only_is_announced_at_the_callers_line():
    import pytest

    g = 7.5

    def local_f(t, x, u, p):                       # a closure: not importable from another process
        return np.array([x[1], g * math.sin(x[0]) - 0.1 * x[1] + u[0]])

    plant = nqcs.System(2, 1, 2, dynamics=local_f, output=pend_h, params={"g": 0.0})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01)
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                             networks=[net])
    with pytest.warns(nqcs.CompileNotice, match="for this process only.*define them in a module") as rec:
        r = nqcs.simulate(s, 0.2, xp0=[0.5, 0.0], xr0=[0.0, 0.0], engine="fast")
    assert any(w.filename == __file__ for w in rec)             # the user's line, not nqcs's
    assert r.meta["engine_info"]["kernel_shared"] and "per process" in r.meta["engine_info"]["kernel_cache"]


def test_the_types_the_helper_compiles_for_are_those_of_a_real_call(monkeypatch):
    # kernels.indirect.prewarm compiles the shared kernel ahead of the run, for types made from placeholders
    # (driver.kernel_argtypes): they must be exactly a run's, or the helper compiles a kernel nobody calls
    import numba

    from nqcs.kernels import driver
    from nqcs.kernels.indirect import _TYPES

    sysm = _pend_of(_pend_mod_here())
    model = compile_model(sysm)
    _, _, P, pk = pack.prepare(model)
    seen = []
    real = driver.kernel_of

    def recording(pk_, method):
        k = real(pk_, method)

        def call(*args):
            seen.append(_TYPES + tuple(numba.typeof(a) for a in args))
            return k(*args)
        return call

    monkeypatch.setattr(driver, "kernel_of", recording)
    r = nqcs.simulate(sysm, 0.2, engine="fast", xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert r.meta["engine_info"]["kernel_shared"] and seen
    assert driver.kernel_argtypes(model, pk, P, pk["HP"], pk["S"]) == seen[-1]


def _pend_mod_here():
    import types as _types

    mod = _types.SimpleNamespace(f=_pend_f, h=_pend_h)
    return mod


def _pend_f(t, x, u, p):
    return np.array([x[1], p["g"] * math.sin(x[0]) - 0.1 * x[1] + u[0]])


def _pend_h(t, x, u, p):
    return np.array([x[0], x[1]])


def test_each_entry_of_the_shared_kernel_is_announced_when_it_is_compiled(monkeypatch):
    """The module's four entries compile one at a time: one cached entry (the lean one) must not hide the
    compile of another (a model with user pieces), which was not announced."""
    import warnings

    from nqcs.kernels import indirect

    class Kern:
        overloads: dict = {}

    monkeypatch.setattr(indirect, "_ANNOUNCED", set())
    monkeypatch.setattr(indirect, "_on_disk", lambda kern, argt: argt == "on disk")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        assert indirect.announce("kernel", "types", Kern())
        assert not indirect.announce("kernel", "types", Kern())          # once per process
        assert indirect.announce("kernel_lean", "types", Kern())          # another entry: its own notice
        assert not indirect.announce("kernel_rk45", "on disk", Kern())    # loaded, not compiled
        Kern.overloads = {"here": 1}
        assert not indirect.announce("kernel_rk45_lean", "here", Kern())  # compiled in this process already
    msgs = [str(x.message) for x in w if issubclass(x.category, nqcs.CompileNotice)]
    assert len(msgs) == 2 and "RK4, with user pieces" in msgs[0] and "(RK4)" in msgs[1], msgs
