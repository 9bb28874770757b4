"""nqcs.compile.registry: the kernels find compiled twins there, and never import an example."""
import ast
from pathlib import Path

import numpy as np
from numba import njit

import nqcs
from nqcs.compile import compile_model, registry
from nqcs.compile import pack
from nqcs.kernels import fast

SRC = Path(nqcs.__file__).parent


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield ("." * node.level) + (node.module or "")
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)


def test_the_kernels_import_no_example_and_no_model_class():
    for f in (SRC / "kernels").glob("*.py"):
        for mod in _imports(f):
            assert "examples" not in mod, (f.name, mod)
    # the fast engine's preparation reaches model classes only through compile/ and the component modules
    assert not any("robot_arms" in m for m in _imports(SRC / "kernels" / "fast.py"))


def test_the_arms_are_recognised_through_the_registry():
    from nqcs.examples import robot_arms as ra

    m = compile_model(ra.build("rr", "time", T=0.01, Delta=0.0))
    ft = registry.flow_for(m)
    assert ft is not None and ft.name == "robot-arms"
    pk = pack.prepare(m)[3]
    assert "cached: " in pk["kernel_cache"] and "arms_rhs" in open(pk["kernel_cache"].split("cached: ", 1)[1]).read()
    assert registry.twin_of(ra.arms_dynamics) is not None


def _cube(t, x, u, p):
    return np.array([-x[0] ** 3 + u[0]])


@njit
def _cube_nb(t, x, u, p):
    out = np.empty(1)
    out[0] = -x[0] ** 3 + u[0] + p[0][0]
    return out


def test_a_registered_twin_replaces_numbas_own_compile_of_the_python_piece():
    from nqcs.kernels.indirect import IndirectKernel

    # the twin adds p[0][0] = 0.0 (the packed parameter): its use is visible in prepare's packed tuple
    registry.register_twin(_cube, _cube_nb, lambda params: (np.array([0.0]),))
    plant = nqcs.System(n_states=1, n_inputs=1, n_outputs=1, dynamics=_cube,
                        output=nqcs.LinearMap(np.eye(1), np.zeros((1, 1))), name="cube")
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, 1.0]]),
                             networks=[nqcs.Network("n", [nqcs.Node("y", ["yp", "yr"])], T=0.01)])
    _, _, Q, pk = pack.prepare(compile_model(s))
    # the twin's packed parameter, not the user's params: the first entry of the flow's one float vector
    # (nqcs.kernels.indirect; the plant dynamics' parameters come first)
    assert isinstance(pk["kernel"], IndirectKernel) and Q[0] == 0.0
    # the generated, cached kernel calls the twin by name
    path = pk["kernel_cache"].split("cached: ", 1)[1]
    assert "test_registry._cube_nb" in open(path).read() or "_cube_nb" in open(path).read()
    a = nqcs.simulate(s, 1.0, xp0=[1.0], xr0=[0.0], engine="fast")
    b = nqcs.simulate(s, 1.0, xp0=[1.0], xr0=[0.0], engine="reference")
    np.testing.assert_allclose(a.x_p, b.x_p, rtol=1e-12, atol=1e-12)


def test_user_functions_are_keyed_by_identity_not_by_id():
    fns = []
    for k in range(3):
        def f(t, x, u, p, k=k):
            return np.array([-x[0] + k])
        fns.append(f)
    jitted = [pack._twin(f, nqcs.System(1, 1, 1, dynamics=f, output=nqcs.LinearMap(np.eye(1), np.zeros((1, 1)))),
                         "plant", "dynamics", 1, 1, 1)[0] for f in fns]
    assert len({id(j) for j in jitted}) == 3
    assert all(pack._USER_JIT[f][1] is j for f, j in zip(fns, jitted))          # (digest, dispatcher)


def test_one_status_enum_serves_kernels_front_door_and_results():
    from nqcs.errors import STATUS_NAMES, Status

    assert (fast._K_OK, fast._K_DIVERGED, fast._K_ORDER, fast._K_SIGNAL, fast._K_GAMMA, fast._K_CANCEL,
            fast._K_NODE, fast._K_QUANT) == tuple(
        int(s) for s in Status)
    assert STATUS_NAMES == {0: "success", 1: "diverged"}
    assert nqcs.STATUS_DIVERGED is Status.DIVERGED and Status.NONFINITE_GAMMA.label == "nonfinite-gamma"


def test_a_new_kernel_is_announced_once(tmp_path, monkeypatch):
    import warnings

    from nqcs.kernels import generated

    monkeypatch.setenv("NQCS_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(generated, "_LOADED", {})
    plant = nqcs.System(1, 1, 1, dynamics=_cube, output=nqcs.LinearMap(np.eye(1), np.zeros((1, 1))))
    registry._TWINS.pop(_cube, None)
    s = nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1.0, 1.0]]),
                             networks=[nqcs.Network("n", [nqcs.Node("y", ["yp", "yr"])], T=0.01)])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        pack.prepare(compile_model(s))
    assert any(issubclass(x.category, nqcs.CompileNotice) and "once on this machine" in str(x.message) for x in w)
    monkeypatch.setattr(generated, "_LOADED", {})
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        pack.prepare(compile_model(s))                  # the file exists: no announcement
    assert not any(issubclass(x.category, nqcs.CompileNotice) for x in w)
