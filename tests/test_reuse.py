"""simulate() keeps a system's compiled model and prepared engines between calls (nqcs.simulate._reused).

The second call of the same system skips the checks and the packing; what it runs must still be what the
system is *now*: a parameter, a matrix or a module global edited in place between the calls gives the answer
of a freshly built system, never the first call's.
"""
from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

import nqcs
from helpers import assert_same, linear_loop

sim_mod = importlib.import_module("nqcs.simulate")
KW = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0])


def _counting(monkeypatch):
    calls = []
    real = sim_mod.compile_model

    def counted(system):
        calls.append(system)
        return real(system)

    monkeypatch.setattr(sim_mod, "compile_model", counted)
    return calls


@pytest.mark.parametrize("engine", ["fast", "reference"])
def test_a_second_call_of_the_same_system_reuses_its_model_and_gives_the_same_answer(monkeypatch, engine):
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=0.5, rho=0.5, lambda_bar=0.5))
    calls = _counting(monkeypatch)
    first = nqcs.simulate(sysm, 0.5, engine=engine, **KW)
    second = nqcs.simulate(sysm, 0.5, engine=engine, **KW)
    assert len(calls) == 1
    assert np.array_equal(first.x_p, second.x_p) and np.array_equal(first.events()["t"], second.events()["t"])
    assert second.meta["engine_info"]["compile_s"] == 0.0 if engine == "fast" else True
    nqcs.simulate(linear_loop(), 0.5, engine=engine, **KW)            # another system object: compiled anew
    assert len(calls) == 2


def test_a_parameter_edited_in_place_is_seen_by_the_next_call(monkeypatch):
    sysm = linear_loop(amp=1.0)
    first = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    calls = _counting(monkeypatch)
    sysm.feedforward.params["amp"] = 3.0
    second = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    assert len(calls) == 1                                            # made anew
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert np.array_equal(second.x_p, nqcs.simulate(linear_loop(amp=3.0), 0.5, engine="fast", **KW).x_p)
    assert_same(second, nqcs.simulate(sysm, 0.5, engine="reference", **KW))
    n = len(calls)                                                    # the reference run reused the model
    sysm.feedforward.params["amp"] = -0.0                           # by its bits: -0.0 is not 0.0
    nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    sysm.feedforward.params["amp"] = 0.0
    nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    assert len(calls) == n + 2


def test_a_matrix_edited_in_place_is_seen_by_the_next_call():
    sysm = linear_loop()
    first = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    M = sysm.plant.dynamics.M
    assert isinstance(sysm.plant.dynamics, nqcs.LinearMap)
    M[1, 0] -= 1.0                                                    # a stiffer plant, edited in place
    second = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(sysm, 0.5, engine="reference", **KW))
    fresh = linear_loop()
    fresh.plant.dynamics.M[1, 0] -= 1.0
    assert np.array_equal(second.x_p, nqcs.simulate(fresh, 0.5, engine="fast", **KW).x_p)


def test_a_module_global_changed_between_calls_is_compiled_anew(tmp_path, monkeypatch):
    (tmp_path / "ureuse_glob.py").write_text(
        "import math\nimport numpy as np\n\nDAMP = 0.1\n\n\n"
        "def f(t, x, u, p):\n    return np.array([x[1], p['g'] * math.sin(x[0]) - DAMP * x[1] + u[0]])\n\n\n"
        "def h(t, x, u, p):\n    return np.array([x[0], x[1]])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    mod = importlib.import_module("ureuse_glob")
    plant = nqcs.System(2, 1, 2, dynamics=mod.f, output=mod.h, params={"g": 9.81})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01)
    sysm = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                                networks=[net])
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    first = nqcs.simulate(sysm, 1.0, engine="fast", **kw)
    mod.DAMP = 0.9                                   # numba froze 0.1 into the first kernel
    second = nqcs.simulate(sysm, 1.0, engine="fast", **kw)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(sysm, 1.0, engine="reference", **kw))


@dataclasses.dataclass
class MutableGain:
    """A user object with a field that may change between calls: never fingerprinted, always prepared anew."""

    k: float = 1.0

    def __call__(self, e, mu, m, kappa, b, layout):
        return self.k * float(np.sqrt(np.sum(e ** 2)))


def test_a_system_with_a_user_object_is_prepared_at_every_call(monkeypatch):
    w = MutableGain()
    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=0.5, rho=0.5, lambda_bar=0.5, W=w))
    assert sim_mod._fingerprint(sysm) is None
    calls = _counting(monkeypatch)
    first = nqcs.simulate(sysm, 0.5, engine="reference", **KW)
    w.k = 50.0
    second = nqcs.simulate(sysm, 0.5, engine="reference", **KW)
    assert len(calls) == 2
    assert int(first.transmissions.sum()) != int(second.transmissions.sum())


def test_the_kept_model_goes_with_its_system_and_never_into_a_copy_or_a_pickle():
    import copy
    import gc
    import pickle
    import weakref

    sysm = linear_loop()
    nqcs.simulate(sysm, 0.1, engine="fast", **KW)
    assert "_nqcs_reused" in vars(sysm)
    assert "_nqcs_reused" not in vars(pickle.loads(pickle.dumps(sysm)))
    assert "_nqcs_reused" not in vars(copy.copy(sysm)) and "_nqcs_reused" not in vars(copy.deepcopy(sysm))
    alive = weakref.ref(sysm)
    del sysm
    gc.collect()
    assert alive() is None                                            # no table keeps the system alive


def test_a_closure_whose_cell_changes_between_calls_is_never_served_stale():
    # found by an adversarial check: the second call ran the first call's k
    def make(k):
        def dyn(t, x, u, p):
            return np.array([x[1], -k * x[0] - x[1] + u[0]])
        return dyn

    def out(t, x, u, p):
        return np.array([x[0], x[1]])

    def build(f):
        plant = nqcs.System(2, 1, 2, dynamics=f, output=out, name="plant")
        nodes = [nqcs.Node("y1", ["yp[0]", "yr[0]"]), nqcs.Node("y2", ["yp[1]", "yr[1]"]), nqcs.Node("u", ["uc[0]"])]
        return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, -1.0, 1.0, 1.0]]),
                                    networks=[nqcs.Network("net", nodes, T=0.05, Delta=0.01)])

    f = make(2.0)
    sysm = build(f)
    first = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    f.__closure__[0].cell_contents = 5.0
    second = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(build(make(5.0)), 0.5, engine="reference", **KW))


def test_a_large_array_inside_a_tuple_global_is_hashed_by_its_values():
    from nqcs.kernels.generated import _code_digest

    g = {"BIG": (np.full(2000, 2.0),)}
    exec("def f(t, x, u, p):\n    return -BIG[0][1000] * x\n", g)     # noqa: S102 - a test's own text
    before = _code_digest([g["f"]])
    g["BIG"][0][1000] = 5.0
    assert _code_digest([g["f"]]) != before


def _plant_system(dyn):
    def out(t, x, u, p):
        return np.array([x[0], x[1]])

    plant = nqcs.System(2, 1, 2, dynamics=dyn, output=out, name="plant")
    nodes = [nqcs.Node("y1", ["yp[0]", "yr[0]"]), nqcs.Node("y2", ["yp[1]", "yr[1]"]), nqcs.Node("u", ["uc[0]"])]
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, -1.0, 1.0, 1.0]]),
                                networks=[nqcs.Network("net", nodes, T=0.05, Delta=0.01)])


def test_a_global_of_a_function_without_a_module_edited_between_two_systems_is_never_served_stale():
    # a function typed interactively (no importable module): the compiled engine injects it into a kernel of
    # this process; a second system built with the same function after its global changed runs the new value
    g = {"np": np, "K": 2.0}
    exec("def dyn(t, x, u, p):\n    return np.array([x[1], -K * x[0] - x[1] + u[0]])\n", g)  # noqa: S102
    first = nqcs.simulate(_plant_system(g["dyn"]), 0.5, engine="fast", **KW)
    g["K"] = 5.0
    second = nqcs.simulate(_plant_system(g["dyn"]), 0.5, engine="fast", **KW)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(_plant_system(g["dyn"]), 0.5, engine="reference", **KW))


def test_a_closure_cell_holding_a_function_is_followed():
    from nqcs.kernels.generated import _code_digest

    def make(helper):
        def f(t, x, u, p):
            return helper(x)
        return f

    def double(x):
        return 2.0 * x

    def triple(x):
        return 3.0 * x

    f = make(double)
    before = _code_digest([f])
    f.__closure__[0].cell_contents = triple
    assert _code_digest([f]) != before


def test_a_constant_of_a_module_reached_through_another_module_is_hashed(tmp_path, monkeypatch):
    import sys

    from nqcs.kernels.generated import _code_digest

    pkg = tmp_path / "nqcs_test_pkg_chain"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from . import sub\n")
    (pkg / "sub.py").write_text("K = 2.0\n")
    (tmp_path / "nqcs_test_chain_user.py").write_text(
        "import nqcs_test_pkg_chain as pkg\n\ndef f(t, x, u, p):\n    return -pkg.sub.K * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    user = importlib.import_module("nqcs_test_chain_user")
    try:
        before = _code_digest([user.f])
        sys.modules["nqcs_test_pkg_chain.sub"].K = 5.0
        assert _code_digest([user.f]) != before
    finally:
        for m in ("nqcs_test_chain_user", "nqcs_test_pkg_chain", "nqcs_test_pkg_chain.sub"):
            sys.modules.pop(m, None)


def test_keyword_defaults_are_hashed():
    from nqcs.kernels.generated import _code_digest

    def f(t, x, u, p, *, k=2.0):
        return -k * x

    before = _code_digest([f])
    f.__kwdefaults__["k"] = 5.0
    assert _code_digest([f]) != before


def test_a_recorded_trace_edited_in_place_is_checked_against_the_memory_again():
    # a small run's memory check is kept with the model, but not for a trace: its intervals can be edited in
    # place, and the estimate with them (a trace of 1e-9 s intervals over 1e4 s would need terabytes)
    from nqcs.errors import TooLargeError

    tr = nqcs.Trace([0.05] * 4, [0.01] * 4, repeat=True)
    sysm = linear_loop(T=0.05, Delta=0.01, eps=0.01, timing=tr)
    nqcs.simulate(sysm, 10.0, engine="fast", store="events", **KW)
    nqcs.simulate(sysm, 10.0, engine="fast", store="events", **KW)          # kept: the same model
    tr.intervals[:] = 1e-9
    with pytest.raises(TooLargeError):
        nqcs.simulate(sysm, 1e4, engine="fast", store="events", **KW)
    with pytest.raises(TooLargeError):
        nqcs.simulate(sysm, 10.0, engine="fast", store="events", **KW)


def test_a_function_of_a_script_is_never_run_from_numbas_stale_disk_cache(tmp_path):
    # found by an adversarial check: a function in __main__ reading a global was injected into the per-process
    # kernel as the twin nqcs had tried it with, which numba's disk cache loaded with the global it had frozen in
    # an earlier process (numba checks the file and the bytecode, not the globals)
    import os
    import subprocess
    import sys

    script = tmp_path / "user_script.py"
    script.write_text(
        "import os, numpy as np, nqcs\n"
        "K = float(os.environ['KK'])\n"
        "def dyn(t, x, u, p):\n    return np.array([x[1], -K * x[0] - x[1] + u[0]])\n"
        "def out(t, x, u, p):\n    return np.array([x[0], x[1]])\n"
        "plant = nqcs.System(2, 1, 2, dynamics=dyn, output=out, name='plant')\n"
        "nodes = [nqcs.Node('y1', ['yp[0]', 'yr[0]']), nqcs.Node('y2', ['yp[1]', 'yr[1]']), nqcs.Node('u', ['uc[0]'])]\n"
        "s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, -1.0, 1.0, 1.0]]),\n"
        "                         networks=[nqcs.Network('net', nodes, T=0.05, Delta=0.01)])\n"
        "kw = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0])\n"
        "f = nqcs.simulate(s, 0.5, engine='fast', **kw).x_p[-1]\n"
        "r = nqcs.simulate(s, 0.5, engine='reference', **kw).x_p[-1]\n"
        "print(float(np.max(np.abs(f - r))))\n")
    env = dict(os.environ, NQCS_CACHE_DIR=str(tmp_path / "nqcs"), NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               NQCS_COMPILE_HELPER="0", PYTHONWARNINGS="ignore")
    for kk in ("2.0", "5.0"):
        p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=dict(env, KK=kk),
                           check=True, cwd=tmp_path)
        assert float(p.stdout.split()[-1]) < 1e-9, (kk, p.stdout, p.stderr[-2000:])


def test_numpy_scalars_functions_in_tuples_enum_classes_and_deep_chains_change_the_digest():
    import enum

    from nqcs.kernels.generated import _code_digest

    def h2(x):
        return 2.0 * x

    def h3(x):
        return 3.0 * x

    class E(enum.IntEnum):
        A = 2

    g = {"np": np, "K32": np.float32(2.0), "KI": np.int64(2), "H": (h2,), "E": E}
    exec("def f(t, x, u, p):\n    return H[0](x) * K32 * KI * E.A\n", g)   # noqa: S102 - a test's own text
    seen = {_code_digest([g["f"]])}
    for name, new in (("K32", np.float32(5.0)), ("KI", np.int64(5)), ("H", (h3,))):
        g[name] = new
        seen.add(_code_digest([g["f"]]))
    E2 = enum.IntEnum("E", {"A": 5})
    E2.__qualname__ = E.__qualname__
    g["E"] = E2
    seen.add(_code_digest([g["f"]]))
    assert len(seen) == 5
    # a call chain deeper than the walk follows gets a digest that never matches (nothing is reused)
    chain = {"np": np}
    exec("def c0(x):\n    return x\n", chain)                            # noqa: S102
    for k in range(1, 260):
        exec(f"def c{k}(x):\n    return c{k - 1}(x)\n", chain)           # noqa: S102
    assert _code_digest([chain["c259"]]) != _code_digest([chain["c259"]])


def test_a_run_given_a_seedsequence_is_redone_from_its_meta_after_the_first():
    sysm = linear_loop(T=0.05, Delta=0.02, eps=0.01, timing="uniform")
    ss = np.random.SeedSequence(5)
    a = nqcs.simulate(sysm, 1.0, seed=ss, **KW)
    b = nqcs.simulate(sysm, 1.0, seed=ss, **KW)
    for r in (a, b):
        m = r.meta
        again = nqcs.simulate(sysm, 1.0, seed=np.random.SeedSequence(
            int(m["seed_entropy"]), spawn_key=tuple(m["seed_spawn_key"]),
            n_children_spawned=m["seed_children_offset"]), **KW)
        assert np.array_equal(again.event_t, r.event_t) and np.array_equal(again.x_p, r.x_p)
    assert not np.array_equal(a.event_t, b.event_t) and b.meta["seed_children_offset"] == 1


def test_a_plain_enum_member_global_and_a_function_reached_again_change_the_digest():
    # found by a second adversarial check: a plain Enum member (not an int) was skipped by the digest, and
    # a function reached a second time under another name left no trace in it
    import enum

    from nqcs.kernels.generated import _code_digest

    class Color(enum.Enum):
        RED = 1.0
        BLUE = 4.0

    def fa(x):
        return x

    def fb(x):
        return 2.0 * x

    g = {"np": np, "Color": Color, "CM": Color.RED, "fa": fa, "fb": fb, "G1": fa}
    exec("def f(t, x, u, p):\n    k = 1.0 if CM == Color.RED else 4.0\n"   # noqa: S102 - a test's own text
         "    return fa(x) + fb(x) + G1(x) * k\n", g)
    before = _code_digest([g["f"]])
    g["CM"] = Color.BLUE
    after_enum = _code_digest([g["f"]])
    g["G1"] = fb
    after_alias = _code_digest([g["f"]])
    assert len({before, after_enum, after_alias}) == 3


def test_a_plain_enum_member_global_is_never_served_stale_by_the_compiled_engine():
    import enum

    class Sh(enum.Enum):
        LO = 2.0
        HI = 5.0

    g = {"np": np, "Sh": Sh, "S": Sh.LO}
    exec("def dyn(t, x, u, p):\n    k = 2.0 if S == Sh.LO else 5.0\n"       # noqa: S102
         "    return np.array([x[1], -k * x[0] - x[1] + u[0]])\n", g)
    sysm = _plant_system(g["dyn"])                 # the same system, so the kept model is what is at stake
    first = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    g["S"] = Sh.HI
    second = nqcs.simulate(sysm, 0.5, engine="fast", **KW)
    assert not np.allclose(first.x_p[-1], second.x_p[-1])
    assert_same(second, nqcs.simulate(sysm, 0.5, engine="reference", **KW))


def test_the_fingerprints_lazy_set_up_done_twice_at_once_leaves_it_whole(monkeypatch):
    """Threads calling simulate for the first time at once each ran the set-up; extending the list twice had
    made every later call of the process fail (ValueError: too many values to unpack)."""
    sim = importlib.import_module("nqcs.simulate")

    class Racy(list):
        seen = 0

        def __bool__(self):                 # empty to the first two callers, as to two threads at once
            Racy.seen += 1
            return Racy.seen > 2 and len(self) > 0

    monkeypatch.setattr(sim, "_FP", Racy())
    from nqcs.examples import robot_arms as ra

    sysm = ra.build("rr", "event", T=0.01, Delta=0.0015, w_reading="eq-33")
    a, b = sim._fingerprint(sysm), sim._fingerprint(sysm)
    assert len(sim._FP) == 10 and a == b and a is not None
    assert sim._fingerprint(sysm) == a


def test_a_function_called_compiled_under_a_profiler_keeps_its_cache_key():
    """numba's dispatcher clears CO_OPTIMIZED on the user's code object when it is called under a profiler
    (cProfile): the key of the generated module must not change with it (the same model compiled anew,
    mid-process, the first time a user profiled a script)."""
    import cProfile

    import numba

    from nqcs.kernels.generated import _code_digest

    ns = {}
    exec("def g(x):\n    return x * 2.0 + 1.0\n", ns)  # noqa: S102 - a fresh function: its own code object
    g = ns["g"]
    before = _code_digest([g])
    prof = cProfile.Profile()
    prof.enable()
    try:
        numba.njit(g)(1.0)
    finally:
        prof.disable()
    assert _code_digest([g]) == before


def test_a_builtin_a_numpy_function_or_an_nqcs_function_bound_to_a_global_changes_the_digest():
    """A helper module's ``op = math.sqrt`` edited to ``math.exp`` (or ``np.sum`` to ``np.max``, a ufunc, an
    nqcs helper, the module bound to a name) had kept the kernel's key: the fast engine ran the old one."""
    import cmath
    import math

    from nqcs.compile import layout
    from nqcs.kernels.generated import _code_digest

    g = {"np": np, "m": math}
    exec("def f(x):\n    return OP(x) + R(x) + U(x) + L(x, x) + m.sqrt(1.0)\n", g)   # noqa: S102
    seen = set()
    for op, r, u, lay, m in ((math.sqrt, np.sum, np.sqrt, layout.e_eta, math),
                             (math.exp, np.sum, np.sqrt, layout.e_eta, math),
                             (math.exp, np.max, np.sqrt, layout.e_eta, math),
                             (math.exp, np.max, np.exp, layout.e_eta, math),
                             (math.exp, np.max, np.exp, layout.eta, math),
                             (math.exp, np.max, np.exp, layout.eta, cmath)):
        g.update(OP=op, R=r, U=u, L=lay, m=m)
        seen.add(_code_digest([g["f"]]))
        assert _code_digest([g["f"]]) in seen                        # the same values: the same digest
    assert len(seen) == 6


def test_a_helper_modules_alias_edited_on_disk_is_never_served_stale(tmp_path, monkeypatch):
    import importlib
    import sys

    (tmp_path / "alias_hlp.py").write_text("import math\nop = math.sqrt\n")
    (tmp_path / "alias_w.py").write_text("import numpy as np\nfrom alias_hlp import op\n\n\n"
                                         "def w(e, mu, m, kappa, b, layout):\n    return op(np.sum(e * e) + 1e-3)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    runs = []
    for src in ("import math\nop = math.sqrt\n", "import math\nop = math.exp\n"):
        (tmp_path / "alias_hlp.py").write_text(src)
        for name in ("alias_hlp", "alias_w"):
            sys.modules.pop(name, None)
        w = importlib.import_module("alias_w").w
        sysm = linear_loop(trigger=nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=w))
        fast = nqcs.simulate(sysm, 2.0, engine="fast", **KW)
        assert fast.meta["engine"] == "fast", fast.meta["engine_info"]
        assert fast.agrees_with(nqcs.simulate(sysm, 2.0, engine="reference", **KW), atol=1e-9), src
        runs.append(int(fast.transmissions.sum()))
    assert runs[0] != runs[1]
    for name in ("alias_hlp", "alias_w"):
        sys.modules.pop(name, None)


def test_a_vectorized_or_cfunc_helper_a_jitclass_and_a_named_tuples_fields_change_the_digest():
    """numba objects around user code (a @vectorize ufunc, a @cfunc, a jitclass) are hashed by the Python
    code behind them, and a named tuple by its field names (numba reads ``op.a`` by name): each edit had kept
    the kernel's key."""
    import math
    from collections import namedtuple

    import numba
    from numba.experimental import jitclass

    from nqcs.kernels.generated import _code_digest

    def make(src):
        g = {"__name__": "digest_case", "math": math, "numba": numba, "jitclass": jitclass, "namedtuple": namedtuple}
        exec(src, g)                                                  # noqa: S102 - a test's own text
        exec("def f(x):\n    return OP(x)\n", g)                      # noqa: S102
        return _code_digest([g["f"]])

    for kind in ("vectorize", "cfunc"):
        deco = "@numba.vectorize" if kind == "vectorize" else "@numba.cfunc('float64(float64)')"
        a = make(f"{deco}\ndef OP(x):\n    return math.sqrt(x)\n")
        assert a == make(f"{deco}\ndef OP(x):\n    return math.sqrt(x)\n")
        assert a != make(f"{deco}\ndef OP(x):\n    return math.exp(x)\n"), kind
    jc = ("@jitclass([('v', numba.float64)])\nclass OP:\n    def __init__(self, v):\n        self.v = v\n"
          "    def get(self):\n        return math.{}(self.v)\n")
    assert make(jc.format("sqrt")) == make(jc.format("sqrt")) != make(jc.format("exp"))
    nt = "NT = namedtuple('NT', '{}')\nOP = NT(1.0, 30.0)\n"
    assert make(nt.format("a b")) == make(nt.format("a b")) != make(nt.format("b a"))
