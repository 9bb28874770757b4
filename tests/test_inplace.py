"""The in-place form of user functions (nqcs.compile.inplace): ``return np.array([...])`` rewritten into
writes into the kernel's own vector.

Checked here: the rewritten text against the function itself (executed as plain Python on random
inputs, independently of numba), every shape that must keep the returning form, a file edited after
import, the kernel module that uses the rewrite (against the reference engine, and with no allocation
per right-hand side), and the fallback when a rewritten form disagrees with its function.
"""
from __future__ import annotations

import importlib
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import nqcs
from helpers import assert_same
from nqcs.compile import compile_model, pack
from nqcs.compile.inplace import OUT, inplace_source


# -- functions of every rewritten shape (module level: the rewrite reads this file) ----------------------------
def f_elems(t, x, u, p):
    a = p["a"]
    return np.array([x[1], -a * math.sin(x[0]) + u[0] - 0.1 * x[1] + t])


def f_tuple_dtype(t, x, u, p):
    return np.array((x[0] + x[1], x[0] * x[1]), dtype=np.float64)


def f_branches(t, x, u, p):
    if x[0] > 0.0:
        return np.array([x[0], 1.0])
    for k in range(2):
        if u[k] < -1.0:
            return np.asarray([u[k], 2.0])
    return np.array([x[1], 3.0])


def f_buffer(t, x, u, p):
    out = np.zeros(2)
    for i in range(2):
        out[i] += x[i] * p["a"] + u[i]
    return out


def f_buffer_empty(t, x, u, p):
    y = np.empty(2)
    y[1] = x[0]
    y[0] = x[1] - u[1]
    return y


def f_copy(t, x, u, p):
    return x.copy()


def f_npcopy(t, x, u, p):
    return np.copy(u)


def f_swapping(t, x, u, p):
    # the elements read each other's inputs in order: a rewrite writing before evaluating would differ if
    # out aliased x (it never does in the kernel; evaluated first, then written, anyway)
    return np.array([x[1], x[0]])


# -- functions that must keep the returning form ---------------------------------------------------------------
def g_expr(t, x, u, p):
    return x * 2.0


def g_wrong_length(t, x, u, p):
    return np.array([x[0], x[1], 0.0])


def g_star(t, x, u, p):
    return np.array([*x])


def g_buffer_twice(t, x, u, p):
    out = np.zeros(2)
    out = np.zeros(2)
    return out


def g_buffer_dynamic(t, x, u, p):
    out = np.zeros(x.size)
    return out


def g_buffer_in_loop(t, x, u, p):
    for _ in range(1):
        out = np.zeros(2)
    return out


def g_copy_rebound(t, x, u, p):
    x = x + 1.0
    return x.copy()


def g_nested(t, x, u, p):
    def h(v):
        return v

    return np.array([h(x[0]), x[1]])


def g_np_rebound(t, x, u, p):
    np = 3
    return np


def g_mixed(t, x, u, p):
    if x[0] > 0:
        return np.array([x[0], x[1]])
    return x + 1.0


def g_kwarg(t, x, u, p):
    return np.array([x[0], x[1]], dtype=np.int64)


def _deco(f):
    return f


@_deco
def g_decorated(t, x, u, p):
    return np.array([x[0], x[1]])


g_lambda = lambda t, x, u, p: np.array([x[0], x[1]])  # noqa: E731


def _closure():
    k = 2.0

    def g_closure(t, x, u, p):
        return np.array([k * x[0], x[1]])

    return g_closure


REWRITTEN = [f_elems, f_tuple_dtype, f_branches, f_buffer, f_buffer_empty, f_copy, f_npcopy, f_swapping]
KEPT = [g_expr, g_wrong_length, g_star, g_buffer_twice, g_buffer_dynamic, g_buffer_in_loop, g_copy_rebound,
        g_nested, g_np_rebound, g_mixed, g_kwarg, g_decorated, g_lambda, _closure()]


def _python_form(fn, text):
    """The rewritten text executed as plain Python against ``fn``'s globals (no numba)."""
    ns = dict(fn.__globals__)
    exec(compile(text, "<rewritten>", "exec"), ns)  # noqa: S102 - nqcs's own generated text
    return ns["_ip"]


vec2 = st.lists(st.floats(-3, 3), min_size=2, max_size=2).map(np.array)


@settings(max_examples=60, deadline=None)
@given(t=st.floats(0, 5), x=vec2, u=vec2, a=st.floats(-2, 2))
def test_each_rewritten_form_writes_what_the_function_returns(t, x, u, a):
    for fn in REWRITTEN:
        got = inplace_source(fn, "_ip", (2, 2, 2))
        assert got is not None, fn.__name__
        g = _python_form(fn, got[0])
        out = np.full(2, np.nan)
        assert g(t, x.copy(), u.copy(), {"a": a}, out) is None
        want = fn(t, x.copy(), u.copy(), {"a": a})
        assert np.array_equal(out, want), fn.__name__


def test_the_rewritten_text_writes_into_out_and_allocates_nothing():
    text, checked = inplace_source(f_elems, "_ip", (2, 2, 2))
    assert not checked
    assert f"def _ip(t, x, u, p, {OUT}):" in text
    assert "np.array" not in text and f"{OUT}[0] = _nqcs_t0" in text and f"{OUT}[1] = _nqcs_t1" in text
    buf, checked = inplace_source(f_buffer, "_ip", (2, 2, 2))
    assert checked                            # it writes at indices of its own: compiled with bounds checks
    assert "np.zeros" not in buf and f"out = {OUT}" in buf and f"{OUT}[:] = 0.0" in buf
    assert "raise" not in text + buf          # no check of its own that could raise


def test_shapes_outside_the_rewritten_ones_keep_the_returning_form():
    for fn in KEPT:
        assert inplace_source(fn, "_ip", (2, 2, 2)) is None, getattr(fn, "__name__", fn)
    assert inplace_source(f_copy, "_ip", (3, 2, 2)) is None        # x has 3 values, out 2
    assert inplace_source(f_elems, "_ip", (2, 2, 3)) is None        # two elements, out of 3
    assert inplace_source(np.sin, "_ip", (2, 2, 2)) is None


def test_a_file_edited_after_import_keeps_the_returning_form(tmp_path, monkeypatch):
    mod = tmp_path / "edited_dyn.py"
    mod.write_text("import numpy as np\n\ndef f(t, x, u, p):\n    return np.array([x[0], x[1]])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    m = importlib.import_module("edited_dyn")
    assert inplace_source(m.f, "_ip", (2, 2, 2)) is not None
    mod.write_text("import numpy as np\n\ndef f(t, x, u, p):\n    return np.array([x[1], x[0]])\n")
    assert inplace_source(m.f, "_ip", (2, 2, 2)) is None           # the code in memory is not the file's


# -- in the compiled engine ------------------------------------------------------------------------------------
def pend_f(t, x, u, p):
    return np.array([x[1], p["g"] * math.sin(x[0]) - 0.1 * x[1] + u[0]])


def pend_h(t, x, u, p):
    out = np.empty(2)
    out[0] = x[0]
    out[1] = x[1]
    return out


def pendulum():
    plant = nqcs.System(2, 1, 2, dynamics=pend_f, output=pend_h, params={"g": 9.81})
    net = nqcs.Network("n", [nqcs.Node("p", ["yp[0]", "yr[0]"]), nqcs.Node("v", ["yp[1]", "yr[1]"])], T=0.01,
                       trigger=nqcs.PaperETM(gamma=4.0, rho=0.5, lambda_bar=0.5))
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-20.0, -8.0, 20.0, 8.0]]),
                                networks=[net])


def _module(sysm):
    return pack.prepare(compile_model(sysm))[3]["kernel"].rhs.py_func.__globals__


def test_the_kernel_runs_the_in_place_forms_and_equals_the_reference_engine():
    sysm = pendulum()
    g = _module(sysm)
    assert 0 in g["INPLACE"] and 1 in g["INPLACE"]                 # plant dynamics and output rewritten
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    got = nqcs.simulate(sysm, 2.0, engine="fast", **kw)
    assert got.transmissions.sum() > 0
    assert_same(got, nqcs.simulate(sysm, 2.0, engine="reference", **kw))


def test_a_rewritten_form_that_disagrees_with_its_function_is_not_used(monkeypatch):
    from nqcs.compile import inplace
    from nqcs.kernels import generated

    real = inplace.inplace_source

    def wrong(fn, name, sizes):                 # a rewrite with a defect: the dynamics' elements swapped
        got = real(fn, name, sizes)
        if fn is pend_f and got is not None:
            return got[0].replace(f"{OUT}[0] = _nqcs_t0", f"{OUT}[0] = _nqcs_t1 + 1.0"), got[1]
        return got

    monkeypatch.setattr(inplace, "inplace_source", wrong)
    monkeypatch.setattr(generated, "_INPLACE_TEXT", {})
    monkeypatch.setattr(pack, "_CHECKED", {})
    sysm = pendulum()
    g = _module(sysm)
    assert 0 not in g["INPLACE"] and 1 in g["INPLACE"]             # checked at the trial points, dropped
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert_same(nqcs.simulate(sysm, 1.0, engine="fast", **kw), nqcs.simulate(sysm, 1.0, engine="reference", **kw))


def test_no_allocation_per_right_hand_side(tmp_path):
    # numba's allocation counter, in a process of its own (it must be switched on before numba starts)
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(__import__('pathlib').Path(__file__).parent)!r})
        import numpy as np, nqcs
        from numba.core.runtime import rtsys
        import test_inplace as T
        sysm = T.pendulum()
        kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0], max_step=1e-3)
        for tf in (0.5, 2.0):        # the same system again reuses its schedules: both horizons made first
            nqcs.simulate(sysm, tf, engine="fast", store="events", **kw)
        counts = []
        for tf in (0.5, 2.0):
            a = rtsys.get_allocation_stats().alloc
            nqcs.simulate(sysm, tf, engine="fast", store="events", **kw)
            counts.append(rtsys.get_allocation_stats().alloc - a)
        print(counts[0], counts[1])
    """)
    env = dict(__import__("os").environ, NUMBA_NRT_STATS="1")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    short, long = map(int, out.stdout.split()[-2:])
    # 2,000 right-hand sides a second (RK4, max_step 1e-3): the returning form allocated 2 arrays for each;
    # the in-place forms allocate a fixed number of work arrays per run, whatever its length
    assert long == short < 200


@pytest.mark.parametrize("fn", [f_elems, f_buffer, f_copy])
def test_the_text_compiles_with_numba_and_agrees(fn):
    import numba

    text, _ = inplace_source(fn, "_ip", (2, 2, 2))
    g = numba.njit(_python_form(fn, text))
    x, u = np.array([0.3, -1.2]), np.array([0.5, 2.0])
    out = np.zeros(2)
    g(0.4, x, u, _typed(), out)
    assert np.array_equal(out, fn(0.4, x, u, {"a": 1.5}))


def _typed():
    from numba import typed, types

    d = typed.Dict.empty(types.unicode_type, types.float64)
    d["a"] = 1.5
    return d


# -- defects found by an adversarial check, each with the case that showed it ----------------------------------
def g_two_buffers(t, x, u, p):
    a = np.zeros(2)
    b = np.zeros(2)
    a[0], a[1] = x[0], x[1]
    b[0], b[1] = 0.5 * x[0], 0.5 * x[1]
    if t < 0.5:
        return a
    return b


def test_two_returned_buffers_keep_the_returning_form():
    # both would have been out: the writes into b overwrote a (fast 2 transmissions, reference 20)
    assert inplace_source(g_two_buffers, "_ip", (2, 2, 2)) is None


def f_sign(t, x, u, p):
    return np.array([x[1], math.copysign(9.81, p["g"]) * math.sin(x[0]) - 0.1 * x[1] + u[0]])


def test_a_parameter_of_minus_zero_is_not_the_cached_plus_zero():
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    for g in (0.0, -0.0):
        sysm = pendulum()
        sysm = type(sysm)(plant=nqcs.System(2, 1, 2, dynamics=f_sign, output=pend_h, params={"g": g}),
                          controller=sysm.controller, networks=sysm.networks)
        assert_same(nqcs.simulate(sysm, 1.0, engine="fast", **kw), nqcs.simulate(sysm, 1.0, engine="reference", **kw))


_ANNOTATED = '''
import math
import numpy as np
import numpy.typing as npt

DEFAULTS = {"g": 9.81}


def f(t: float, x: npt.NDArray, u: npt.NDArray, p: dict = DEFAULTS) -> npt.NDArray:
    θ = x[0]
    return np.array([x[1], p["g"] * math.sin(θ) - 0.1 * x[1] + u[0]])


def h(t, x, u, p):
    return np.array([x[0], x[1]])
'''


def _user_model(mod):
    base = pendulum()
    return type(base)(plant=nqcs.System(2, 1, 2, dynamics=mod.f, output=mod.h, params={"g": 9.81}),
                      controller=base.controller, networks=base.networks)


def test_annotations_defaults_and_non_ascii_names_of_the_user_module(tmp_path, monkeypatch):
    # the annotations named a global of the user's module, evaluated where the text ran: a NameError, kept in the
    # cache for every later process
    (tmp_path / "annotated_dyn.py").write_text(_ANNOTATED, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    m = importlib.import_module("annotated_dyn")
    text, _ = inplace_source(m.f, "_ip", (2, 1, 2))
    assert "npt" not in text and "DEFAULTS" not in text and "θ" in text
    sysm = _user_model(m)
    assert 0 in _module(sysm)["INPLACE"]
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert_same(nqcs.simulate(sysm, 1.0, engine="fast", **kw), nqcs.simulate(sysm, 1.0, engine="reference", **kw))


def test_the_same_code_with_another_numpy_is_not_given_the_first_ones_rewrite(tmp_path, monkeypatch):
    body = "\n\ndef f(t, x, u, p):\n    return np.array((x[1], p['g'] * math.sin(x[0]) - 0.1 * x[1] + u[0]))\n"
    (tmp_path / "np_real.py").write_text("import math\nimport numpy as np" + body)
    (tmp_path / "np_fake.py").write_text("import math\nimport np_wrap as np" + body)
    (tmp_path / "np_wrap.py").write_text("import numpy\n\n\ndef array(v):\n    return numpy.array(v)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    real, fake = importlib.import_module("np_real"), importlib.import_module("np_fake")
    assert real.f.__code__ == fake.f.__code__                  # CPython compares code without its file
    from nqcs.kernels import generated

    assert generated._inplace_text(real.f, 0, (2, 1, 2)) is not None
    assert generated._inplace_text(fake.f, 0, (2, 1, 2)) is None   # its np is not numpy


def h_past_the_end(t, x, u, p):
    out = np.zeros(2)
    out[0] = x[0]
    out[1] = x[1]
    if t > 0.3:
        for k in range(2, 6):
            out[k] = 1e300
    return out


def test_a_write_past_a_returned_buffer_is_an_index_error_in_both_engines():
    base = pendulum()
    sysm = type(base)(plant=nqcs.System(2, 1, 2, dynamics=pend_f, output=h_past_the_end, params={"g": 9.81}),
                      controller=base.controller, networks=base.networks)
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    # seen at a trial point (t = 0.7): the compiled engine steps aside, and the run is the reference engine's
    with pytest.warns(nqcs.FallbackWarning, match="indexes past"), pytest.raises(IndexError):
        nqcs.simulate(sysm, 1.0, engine="fast", **kw)
    with pytest.raises(IndexError):
        nqcs.simulate(sysm, 1.0, engine="reference", **kw)
    # where no trial point reaches it, the in-place form's bounds checks raise in the compiled engine itself
    late = type(base)(plant=nqcs.System(2, 1, 2, dynamics=pend_f, output=h_late_past_the_end, params={"g": 9.81}),
                      controller=base.controller, networks=base.networks)
    assert 1 in _module(late)["INPLACE"]
    with pytest.raises(IndexError):
        nqcs.simulate(late, 3.5, engine="fast", **kw)
    with pytest.raises(IndexError):
        nqcs.simulate(late, 3.5, engine="reference", **kw)


def h_late_past_the_end(t, x, u, p):
    out = np.zeros(2)
    out[0] = x[0]
    out[1] = x[1]
    if t > 3.0:                          # after every trial point
        out[2] = 1.0
    return out


def mutating_phi(z, layout):
    v = 0.0
    for k in range(z.size):
        v += z[k] * z[k]
        z[k] = 100.0                 # writes into its argument: the engines must not quantize this
    return v


def test_a_phi_that_writes_into_z_changes_nothing_in_either_engine():
    base = pendulum()
    net = base.networks[0]
    trig = nqcs.PaperETM(gamma=4.0, rho=0.5, lambda_bar=0.5, phi=mutating_phi)
    import dataclasses

    sysm = dataclasses.replace(base, networks=[dataclasses.replace(net, trigger=trig)])
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    assert_same(nqcs.simulate(sysm, 1.0, engine="fast", **kw), nqcs.simulate(sysm, 1.0, engine="reference", **kw))


def f_reads_past_u(t, x, u, p):
    k = 1 if t > 0.5 else 0              # u has one value: u[1] is past its end
    return np.array([x[1], p["g"] * math.sin(x[0]) - 0.1 * x[1] + u[k]])


def test_a_read_past_an_input_is_never_a_silent_answer_of_the_compiled_engine():
    # numba checks no bounds: the compiled form read what lay past u and finished "ok", the reference raised
    base = pendulum()
    sysm = type(base)(plant=nqcs.System(2, 1, 2, dynamics=f_reads_past_u, output=pend_h, params={"g": 9.81}),
                      controller=base.controller, networks=base.networks)
    kw = dict(xp0=[0.5, 0.0], xr0=[0.0, 0.0])
    for engine in ("fast", "auto"):
        with pytest.warns(nqcs.FallbackWarning, match="indexes past an array at t = 0.7"):
            got = nqcs.simulate(sysm, 0.4, engine=engine, **kw)
        assert got.meta["engine"] == "reference"
    with pytest.raises(IndexError):
        nqcs.simulate(sysm, 1.0, engine="reference", **kw)


def test_a_constant_edited_from_0_to_minus_0_after_import_keeps_the_returning_form(tmp_path, monkeypatch):
    src = ("import math\nimport numpy as np\n\n\ndef f(t, x, u, p):\n"
           "    return np.array([x[1], math.copysign(3.0, 0.0) * x[0]])\n")
    mod = tmp_path / "signed_zero_dyn.py"
    mod.write_text(src)
    monkeypatch.syspath_prepend(str(tmp_path))
    m = importlib.import_module("signed_zero_dyn")
    mod.write_text(src.replace("copysign(3.0, 0.0)", "copysign(3.0, -0.0)"))
    assert inplace_source(m.f, "_ip", (2, 1, 2)) is None          # 0.0 == -0.0, but not the same constant
