"""One test per validation rule of the model and the front door: the error names the field and the value."""
import numpy as np
import pytest

import nqcs
from helpers import linear_loop, linear_plant, pd_controller


def _sys(nodes, **kw):
    net = nqcs.Network("net", nodes, T=0.05)
    return nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(), networks=[net], **kw)


@pytest.mark.parametrize("nodes, match", [
    ([nqcs.Node("a", ["yp[0]"]), nqcs.Node("b", ["yp[0]"])],
     r"network 'net', node 'b': signal 'yp\[0\]' is already carried by network 'net', node 'a'"),
    ([nqcs.Node("a", ["yp[2]"])], r"signal 'yp\[2\]' is out of range; channel 'yp' has 2 components"),
    ([nqcs.Node("a", ["yq[0]"])], r"signal reference 'yq\[0\]' is not of the form"),
    ([nqcs.Node("a", ["yp.speed"])], r"signal 'yp.speed' unknown; channel 'yp' has names \['y0', 'y1'\]"),
])
def test_signal_partition_and_references(nodes, match):
    with pytest.raises(ValueError, match=match):
        _sys(nodes)


def test_signal_shared_between_networks_is_refused():
    n1 = nqcs.Network("one", [nqcs.Node("a", ["yp"])], T=0.05)
    n2 = nqcs.Network("two", [nqcs.Node("b", ["yp[1]"])], T=0.05)
    with pytest.raises(ValueError, match=r"network 'two', node 'b': signal 'yp\[1\]' is already carried by "
                                         r"network 'one'"):
        nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(), networks=[n1, n2])


def test_node_and_network_structure():
    with pytest.raises(ValueError, match="node 'a': signals must not be empty"):
        nqcs.Node("a", [])
    with pytest.raises(ValueError, match="network 'net': needs at least one node"):
        nqcs.Network("net", [], T=0.1)
    with pytest.raises(ValueError, match=r"network 'net': duplicate node names \['a'\]"):
        nqcs.Network("net", [nqcs.Node("a", ["yp[0]"]), nqcs.Node("a", ["yp[1]"])], T=0.1)
    with pytest.raises(ValueError, match="networks: need at least one network"):
        nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(), networks=[])
    net = nqcs.Network("n", [nqcs.Node("a", ["yp[0]"])], T=0.1)
    net2 = nqcs.Network("n", [nqcs.Node("b", ["yp[1]"])], T=0.1)
    with pytest.raises(ValueError, match=r"networks: duplicate network names \['n'\]"):
        nqcs.NetworkedSystem(plant=linear_plant(), controller=pd_controller(), networks=[net, net2])


def test_system_dimensions():
    bad_ctrl = nqcs.System.static_gain([[1.0, 1.0]], name="too-small")
    with pytest.raises(ValueError, match=r"controller 'too-small': n_inputs=2, expected 2\*n_y=4"):
        _sys([nqcs.Node("a", ["yp"])], ) if False else nqcs.NetworkedSystem(
            plant=linear_plant(), controller=bad_ctrl, networks=[nqcs.Network("n", [nqcs.Node("a", ["yp"])], T=1)])
    with pytest.raises(ValueError, match="system 'x': n_states=-1 must be non-negative"):
        nqcs.System(n_states=-1, n_inputs=0, n_outputs=0, output=lambda *a: 0, name="x")
    with pytest.raises(TypeError, match="system 'x': dynamics must be callable"):
        nqcs.System(n_states=1, n_inputs=0, n_outputs=1, output=lambda *a: 0, name="x")
    with pytest.raises(ValueError, match=r"system 'lin': A must be square, got shape \(1, 2\)"):
        nqcs.System.linear([[1.0, 2.0]], [[1.0]], [[1.0]], name="lin")


def test_callable_shape_checked_by_name():
    wrong = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=lambda t, x, u, p: np.zeros(3),
                        output=lambda t, x, u, p: x, name="wrong")
    net = nqcs.Network("n", [nqcs.Node("a", ["yp"])], T=0.1)
    sysm = nqcs.NetworkedSystem(plant=wrong, controller=pd_controller(), networks=[net])
    with pytest.raises(ValueError, match=r"plant 'wrong': dynamics\(t, x, u, params\) returned shape \(3,\), "
                                         r"expected \(2,\)"):
        nqcs.simulate(sysm, 1.0, xp0=[0, 0], xr0=[0, 0])


@pytest.mark.parametrize("kw, match", [
    (dict(t_final=0.0), "simulate: t_final=0.0 must be positive"),
    (dict(t_final=float("inf")), "simulate: t_final=inf must be positive and finite"),
    (dict(xp0=[1.0]), "xp0 has length 1, expected 2"),
    (dict(xr0=[0.0, float("nan")]), r"xr0\[1\]=nan must be finite"),
    (dict(method="euler"), r"unknown method 'euler'; valid: \['rk4', 'rk45', 'dop853'\]"),
    (dict(max_step=-1.0), "simulate: max_step=-1.0 must be positive"),
    (dict(zhat0="random"), "zhat0='random': use 'exact', 'zero' or an array of length 6"),
    (dict(zhat0=[0.0]), "zhat0 has length 1, expected 6"),
])
def test_simulate_arguments(kw, match):
    args = dict(t_final=1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    args.update(kw)
    t_final = args.pop("t_final")
    with pytest.raises(ValueError, match=match):
        nqcs.simulate(linear_loop(), t_final, **args)


def test_simulate_wrong_kind():
    with pytest.raises(TypeError, match="system must be a NetworkedSystem, got str"):
        nqcs.simulate("arms", 1.0, xp0=[0], xr0=[0])


@pytest.mark.parametrize("kw, match", [
    (dict(B=[[1.0, 2.0]]), r"B has shape \(1, 2\); it needs 2 rows"),
    (dict(C=[[1.0, 0.0, 0.0, 1.0]]), r"C has shape \(1, 4\); it needs 2 columns"),
    (dict(D=[[0.0, 0.0, 0.0]]), r"D has shape \(1, 3\), expected \(2, 1\)"),
    (dict(A=[[0.0, float("nan")], [0.0, 0.0]]), r"A\[0, 1\]=nan must be finite"),
    (dict(B=[[0.0], [float("inf")]]), r"B\[1, 0\]=inf must be finite"),
])
def test_linear_systems_refuse_wrong_shapes_and_non_finite_entries(kw, match):
    args = dict(A=[[0.0, 1.0], [-2.0, -1.0]], B=[[0.0], [1.0]], C=np.eye(2))
    args.update(kw)
    with pytest.raises(ValueError, match=r"system 'linear': " + match):
        nqcs.System.linear(args["A"], args["B"], args["C"], args.get("D"))
    with pytest.raises(ValueError, match=r"K\[0, 1\]=nan must be finite"):
        nqcs.System.static_gain([[1.0, float("nan")]])


def test_a_plant_feedthrough_is_refused_rather_than_ignored():
    plant = nqcs.System.linear([[0.0, 1.0], [-2.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[0.0], [0.5]], name="p")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05)
    with pytest.raises(ValueError, match=r"plant 'p': a feedthrough D != 0 is not supported"):
        nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-1, -1, 1, 1]]), networks=[net])


_A, _B, _I = np.array([[0.0, 1.0], [-2.0, -1.0]]), np.array([[0.0], [1.0]]), np.eye(2)


@pytest.mark.parametrize("dyn, out, match", [
    (lambda: nqcs.LinearMap([[0.0, np.nan], [0.0, 0.0]], _B), None, r"LinearMap: M\[0, 1\]=nan must be finite"),
    (lambda: nqcs.LinearMap(_A, [[0.0], [np.inf]]), None, r"LinearMap: N\[1, 0\]=inf must be finite"),
    (lambda: nqcs.LinearMap([0.0, 1.0], _B), None, r"LinearMap: M has shape \(1, 2\) and N \(2, 1\) \(a 1-d array "
                                                   r"is one row\)"),
    (lambda: nqcs.LinearMap(np.zeros((2, 2, 1)), _B), None, r"LinearMap: M must be 2-d, got shape \(2, 2, 1\)"),
    (lambda: nqcs.LinearMap([0.0, 1.0], [1.0]), None,
     r"system 'lm': dynamics is a LinearMap whose M has shape \(1, 2\), expected \(2, 2\) \(n_states x n_states\)"),
    (lambda: nqcs.LinearMap(np.eye(3), np.zeros((3, 1))), None,
     r"system 'lm': dynamics is a LinearMap whose M has shape \(3, 3\), expected \(2, 2\)"),
    (lambda: nqcs.LinearMap(_A, np.zeros((2, 2))), None,
     r"system 'lm': dynamics is a LinearMap whose N has shape \(2, 2\), expected \(2, 1\) \(n_states x n_inputs\)"),
    (None, lambda: nqcs.LinearMap(np.zeros((2, 3)), np.zeros((2, 1))),
     r"system 'lm': output is a LinearMap whose M has shape \(2, 3\), expected \(2, 2\) \(n_outputs x n_states\)"),
])
def test_a_linear_map_is_checked_like_system_linear(dyn, out, match):
    """One rule for LinearMap and System.linear: finite 2-d matrices whose shapes fit the system they are in."""
    with pytest.raises(ValueError, match=match):
        nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=(dyn or (lambda: nqcs.LinearMap(_A, _B)))(),
                    output=(out or (lambda: nqcs.LinearMap(_I, np.zeros((2, 1)))))(), name="lm")


def test_a_linear_map_changed_in_place_is_checked_when_attached():
    mine = _A.copy()
    lm = nqcs.LinearMap(mine, _B)
    mine[0, 0] = np.nan                   # the map owns a copy: the caller's array is not the system's
    assert lm.M[0, 0] == 0.0
    lm.M[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"system 'lm': dynamics M\[0, 0\]=inf must be finite"):
        nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=lm, output=nqcs.LinearMap(_I, np.zeros((2, 1))),
                    name="lm")


def _out_additive(t, x, u, p):
    return np.array([x[0] + 5.0 * u[0], x[1]])


def _out_bilinear(t, x, u, p):
    return np.array([x[0] * (1.0 + u[0]), x[1]])


def _out_state_only(t, x, u, p):
    return np.array([x[0], np.sin(x[1])])


def _dyn(t, x, u, p):
    return _A @ x + _B @ u


@pytest.mark.parametrize("role", ["plant", "reference"])
@pytest.mark.parametrize("out, shown", [(_out_additive, r"at t=0, x=\[0\. 0\.\]: y=\[0\. 0\.\] with u=0, "
                                                       r"y=\[5\. 0\.\] with u=\[1\.\]"),
                                        (_out_bilinear, r"at t=0, x=\[1\. 1\.\]")])
def test_an_output_that_reads_u_is_refused_rather_than_dropped(role, out, shown):
    """eq (2)-(3), y = g(x): the engines call the output with u = 0, so a feedthrough would vanish silently."""
    user = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=_dyn, output=out, name="uses-u")
    ok = nqcs.System(n_states=2, n_inputs=1, n_outputs=2, dynamics=_dyn, output=_out_state_only, name="ok")
    kw = {"plant": user, "reference": ok} if role == "plant" else {"plant": ok, "reference": user}
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05)
    sysm = nqcs.NetworkedSystem(controller=pd_controller(), networks=[net], **kw)
    with pytest.raises(ValueError, match=rf"{role} 'uses-u': output\(t, x, u, params\) depends on the input u "
                                         rf"\({shown}.*the output must not depend on u.*move the feedthrough into "
                                         r"the controller"):
        nqcs.simulate(sysm, 0.1, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    kw[role] = ok
    assert nqcs.simulate(nqcs.NetworkedSystem(controller=pd_controller(), networks=[net], **kw), 0.1,
                         xp0=[1.0, 0.5], xr0=[0.0, 0.0], engine="reference").success


def test_a_w_or_phi_of_the_wrong_signature_is_refused_naming_it():
    def w(e, mu, layout):
        return 1.0

    with pytest.raises(TypeError, match=r"trigger 'paper-etm': W .*w\(e, mu, layout\) cannot be called as "
                                        r"\(e, mu, m, kappa, b, layout\)"):
        nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=w)
    with pytest.raises(TypeError, match=r"trigger 'paper-etm': phi .*<lambda>\(z\) cannot be called as \(z, layout\)"):
        nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, phi=lambda z: 0.0)
    # what can be called so is accepted: *args, defaults, a built-in W
    nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=lambda *a: 1.0, phi=lambda z, layout, k=2: 0.0)
    nqcs.PaperETM(gamma=1.0, rho=0.5, lambda_bar=0.5, W=nqcs.WeightedW(0.1))


def test_a_parameter_the_dynamics_read_but_were_not_given_is_named():
    def f(t, x, u, p):
        return np.array([x[1], -p["G"] * x[0] + u[0]])

    plant = nqcs.System(2, 1, 2, dynamics=f, output=lambda t, x, u, p: x.copy(), params={"g": 9.81}, name="pend")
    sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(),
                                networks=[nqcs.Network("n", [nqcs.Node("a", ["yp", "yr", "uc", "uf"])], T=0.01)])
    with pytest.raises(KeyError, match=r"plant 'pend': dynamics\(t, x, u, params\) reads params\['G'\], which is not "
                                       r"given \(params: 'g'\)") as info:
        nqcs.simulate(sysm, 0.1, xp0=[0.1, 0.0], xr0=[0.0, 0.0])
    assert isinstance(info.value, nqcs.errors.ParamsKeyError)


def test_a_key_error_that_is_not_the_parameters_fault_passes_as_it_was():
    """A KeyError of a dict of the function's own, or of one nested in params, is not blamed on params."""
    def own(t, x, u, p):
        modes = {"fast": 2.0}
        return np.array([x[1], -modes[p["mode"]] * x[0] + u[0]])

    def nested(t, x, u, p):
        return np.array([x[1], -p["gains"]["k2"] * x[0] + u[0]])

    for f, params, key in ((own, {"mode": "slow"}, "'slow'"), (nested, {"gains": {"k1": 1.0}}, "'k2'")):
        plant = nqcs.System(2, 1, 2, dynamics=f, output=lambda t, x, u, p: x.copy(), params=params, name="pend")
        sysm = nqcs.NetworkedSystem(plant=plant, controller=pd_controller(),
                                    networks=[nqcs.Network("n", [nqcs.Node("a", ["yp", "yr", "uc", "uf"])], T=0.01)])
        with pytest.raises(KeyError) as info:
            nqcs.simulate(sysm, 0.1, xp0=[0.1, 0.0], xr0=[0.0, 0.0])
        assert type(info.value) is KeyError and str(info.value) == key


def test_the_signature_read_is_that_of_what_is_called():
    import functools

    def inject(f):
        @functools.wraps(f)
        def g(e, mu, m, kappa, b, layout):
            return f(e, mu, m, kappa, b, layout, 0.1)
        return g

    @inject
    def w_omega(e, mu, m, kappa, b, layout, omega):
        return omega

    nqcs.PaperETM(gamma=1.0, rho=0.1, lambda_bar=0.5, W=w_omega)       # the wrapper takes six: accepted

    class OddSignature:
        @property
        def __signature__(self):
            raise RuntimeError("no signature here")

        def __call__(self, e, mu, m, kappa, b, layout):
            return 1.0

    nqcs.PaperETM(gamma=1.0, rho=0.1, lambda_bar=0.5, W=OddSignature())  # left to its first call


def test_agrees_with_refuses_a_tolerance_that_is_not_one():
    res = nqcs.simulate(linear_loop(), 0.2, xp0=[1.0, -0.5], xr0=[0.0, 0.0], engine="reference")
    for bad in (-1.0, float("nan"), "x", None):
        with pytest.raises((ValueError, TypeError), match="agrees_with: atol"):
            res.agrees_with(res, atol=bad)


def test_the_dynamics_get_their_params_as_given_and_a_missing_key_of_any_mapping_is_named():
    import types

    given = {"g": 9.81}

    def same(t, x, u, p):
        assert p is given and type(p) is dict                 # the very dict the user gave
        return np.array([x[1], -p["g"] * x[0] + u[0]])

    def caught(t, x, u, p):
        try:
            k = p["gain"]
        except KeyError:
            k = 1.0
        return np.array([x[1], -k * {"a": 1.0}["gain"] * x[0] + u[0]])    # the function's own dict fails

    def missing(t, x, u, p):
        return np.array([x[1], -p["G"] * x[0] + u[0]])

    def sysm(f, params):
        plant = nqcs.System(2, 1, 2, dynamics=f, output=lambda t, x, u, p: x.copy(), params=params, name="pend")
        return nqcs.NetworkedSystem(plant=plant, controller=pd_controller(), networks=[
            nqcs.Network("n", [nqcs.Node("a", ["yp", "yr", "uc", "uf"])], T=0.01)])

    kw = dict(xp0=[0.1, 0.0], xr0=[0.0, 0.0], engine="reference")
    nqcs.simulate(sysm(same, given), 0.05, **kw)
    with pytest.raises(KeyError) as info:
        nqcs.simulate(sysm(caught, {"g": 1.0}), 0.05, **kw)
    assert type(info.value) is KeyError
    with pytest.raises(nqcs.errors.ParamsKeyError, match=r"reads params\['G'\]"):
        nqcs.simulate(sysm(missing, types.MappingProxyType({"g": 9.81})), 0.05, **kw)
