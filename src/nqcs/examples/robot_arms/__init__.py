"""The paper's numerical example (Section V): two coupled single-link robot arms.

Plant (eq 31), for arm ``i = 1, 2`` with state ``(q_i1, q_i2)`` (angle, velocity)::

    q_i1' = q_i2
    q_i2' = -a_i sin q_i1 + sum_j b_ij (q_1j - q_2j) + c_i u_i

The reference (eq 32) is the same system driven by the feedforward
``u_f^i = 5 sin 5t``. The feedback controller is static and arm-local::

    u_c^i = (1/c_i) [a_i (sin q^_p,i1 - sin q^_r,i1) - (q^_p,i1 - q^_r,i1) - (q^_p,i2 - q^_r,i2)]

(the sign reading consistent with the paper's ``F_eta``, which gives the
tracking-error dynamics ``eta_i2' = -eta_i1 - eta_i2 + coupling`` without
networks; the two printed versions of ``u_c`` differ from it and from each
other in sign -- see docs/paper-notes.md). Each arm has its own network with three nodes:
``q_i1`` (plant and reference angle), ``q_i2`` (plant and reference velocity)
and ``u_i`` (the control ``u_c^i`` and feedforward ``u_f^i`` sent to the
plant). The reference receives ``u_f`` directly.

Every parameter the paper leaves unstated is an argument of :func:`build`
with the default documented in docs/paper-notes.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...design import lambda_bar, rho_bar
from ...errors import fmt_pair
from ...networks import Network, NetworkedSystem, Node
from ...quantizers import UniformQuantizer, Zoom
from ...systems import System
from ...triggers import PaperETM, TimeTriggered

__all__ = ["Params", "plant", "controller", "feedforward", "arm_constants", "etm_constants", "build", "CASES",
           "XP0", "XR0", "PAPER_TABLE1", "W_READINGS", "example_w", "w_omega_default", "w_omega_interval",
           "constants_table", "theorem1_inputs", "PRINTED", "w_reading_lambda"]

#: Initial states used for reproduction (unstated in the paper; docs/paper-notes.md).
XP0 = (0.5, 0.0, -0.5, 0.0)
XR0 = (0.0, 0.0, 0.0, 0.0)

#: Table 1 of the paper, as printed: transmissions (network 1, network 2).
PAPER_TABLE1 = {"rr-event": [887, 1448], "tod-event": [1606, 1838], "time": [2000, 2000]}

#: The two simulated cases of Figs 1-2 (MASP, MAD and horizon as printed).
CASES = {
    "rr": {"protocol": "round-robin", "T": 0.01, "Delta": 0.0015, "horizon": 23.0, "figure": "fig1_rr.png",
           "paper_figure": "Fig. 1"},
    "tod": {"protocol": "try-once-discard", "T": 0.014, "Delta": 0.0025, "horizon": 32.0, "figure": "fig2_tod.png",
            "paper_figure": "Fig. 2"},
}


@dataclass(frozen=True)
class Params:
    """Physical constants of eq (31)-(32).

    ``b`` (the coupling ``b_ij``) is not given in the paper; the default is a
    weak diffusive coupling (docs/paper-notes.md).
    """

    a: tuple[float, float] = (9.81 * 0.2, 9.81 * 0.3)
    c: tuple[float, float] = (2.0, 4.0)
    b: tuple[tuple[float, float], tuple[float, float]] = ((-0.1, -0.1), (0.1, 0.1))
    uf_amplitude: float = 5.0
    uf_frequency: float = 5.0

    def as_dict(self) -> dict:
        return {"a": np.asarray(self.a, float), "c": np.asarray(self.c, float), "b": np.asarray(self.b, float),
                "uf_amplitude": float(self.uf_amplitude), "uf_frequency": float(self.uf_frequency)}


_STATES = ("q11", "q12", "q21", "q22")


def arms_dynamics(t, x, u, params):
    """Eq (31)/(32): ``x = (q11, q12, q21, q22)``, ``u = (u_1, u_2)``."""
    a, b, c = params["a"], params["b"], params["c"]
    dq1 = x[0] - x[2]       # q_11 - q_21
    dq2 = x[1] - x[3]       # q_12 - q_22
    return np.array([
        x[1],
        -a[0] * math.sin(x[0]) + b[0, 0] * dq1 + b[0, 1] * dq2 + c[0] * u[0],
        x[3],
        -a[1] * math.sin(x[2]) + b[1, 0] * dq1 + b[1, 1] * dq2 + c[1] * u[1],
    ])


def arms_output(t, x, u, params):
    """Both coordinates of both arms are measured: ``y = x``."""
    return np.array(x, dtype=float)


def controller_output(t, x, u, params):
    """Static controller; ``u = (y^_p, y^_r)`` (8 entries), returns ``u_c`` (2 entries)."""
    a, c = params["a"], params["c"]
    yp, yr = u[:4], u[4:]
    out = np.empty(2)
    for i in range(2):
        p1, p2, r1, r2 = yp[2 * i], yp[2 * i + 1], yr[2 * i], yr[2 * i + 1]
        # cancels the plant/reference nonlinearity: F_eta of Section V has -(eta_1 + e) - (eta_2 + e)
        out[i] = (a[i] * (math.sin(p1) - math.sin(r1)) - (p1 - r1) - (p2 - r2)) / c[i]
    return out


def feedforward_output(t, x, u, params):
    """``u_f^i = A sin(w t)`` for both arms (the input ``x_r`` is not used)."""
    v = params["uf_amplitude"] * math.sin(params["uf_frequency"] * t)
    return np.array([v, v])


def plant(params: Params = Params()) -> System:
    """The two coupled arms, eq (31) (also the reference system, eq 32)."""
    return System(n_states=4, n_inputs=2, n_outputs=4, dynamics=arms_dynamics, output=arms_output,
                  params=params.as_dict(), state_names=_STATES, input_names=("u1", "u2"),
                  output_names=_STATES, name="robot arms")


def controller(params: Params = Params()) -> System:
    """The emulated static feedback controller (sign reading of docs/paper-notes.md)."""
    return System(n_states=0, n_inputs=8, n_outputs=2, output=controller_output, params=params.as_dict(),
                  output_names=("u1", "u2"), name="arm controller")


def feedforward(params: Params = Params()) -> System:
    """``u_f = (5 sin 5t, 5 sin 5t)``."""
    return System(n_states=0, n_inputs=4, n_outputs=2, output=feedforward_output, params=params.as_dict(),
                  output_names=("u1", "u2"), name="feedforward")


# -- the constants of the example, one consistent set of readings -------------------------------
#: The two readings of W_i that Section V gives (docs/paper-notes.md): the text's
#: ``omega_i |e^i_a| + |mu_i|`` with ``e_a = (e_eta, e_c)``, and eq (33)'s ``|(e_eta, e_r, mu_i)|``.
W_READINGS = ("example-text", "eq-33")

#: Lbar_i0 of Assumption 7 is not printed; it is inferred from the printed
#: rhobar_1 = 0.0501, rhobar_2 = 0.0371 through eq (27): Lbar = 1/rhobar - gamma0.
_RHO_BAR_PRINTED = (0.0501, 0.0371)
_PI = 0.005
_VARRHO0 = 0.05
_ELL = 3
_N_MAX = 0.8        # max_j n^i_j, as printed
_OMEGA_MAX = 0.6    # max_j Omega^i_j, as printed


def w_omega_interval(error_bound: float = _N_MAX, zoom_omega: float = _OMEGA_MAX) -> tuple[float, float]:
    """The example's admissible ``omega_i``: ``(0, (1 - max Omega) / max n)`` = ``(0, 0.5)`` as printed.

    ``error_bound = 0`` (no quantized node) leaves it unbounded.
    """
    return 0.0, math.inf if error_bound == 0 else (1.0 - zoom_omega) / error_bound


def w_omega_default(error_bound: float = _N_MAX, zoom_omega: float = _OMEGA_MAX) -> float:
    """The default ``omega_i``: the midpoint of :func:`w_omega_interval` (unstated in the paper).

    Without a quantized node the interval is unbounded and the printed case's midpoint, 0.25, is used.
    """
    hi = w_omega_interval(error_bound, zoom_omega)[1]
    return 0.5 * hi if math.isfinite(hi) else 0.5 * w_omega_interval()[1]


def _ell(ell) -> int:
    if isinstance(ell, bool) or not isinstance(ell, (int, np.integer)) or ell < 1:
        raise ValueError(f"ell={ell!r}: the number of nodes of an arm's network must be a positive integer")
    return int(ell)


def _proto(protocol):
    proto = {"rr": "round-robin", "tod": "try-once-discard"}.get(protocol, protocol)
    if proto not in ("round-robin", "try-once-discard"):
        raise ValueError(f"protocol={protocol!r}: the example has 'round-robin' (rr) or 'try-once-discard' (tod)")
    return proto


def arm_constants(protocol: str, arm: int, *, w_omega: float | None = None, params: Params = Params(),
                  error_bound: float = _N_MAX, zoom_omega: float = _OMEGA_MAX, ell: int = _ELL) -> dict:
    """The constants of Assumptions 5-7 for one arm, from the printed formulas (one consistent reading).

    ``ell`` is the number of nodes of the arm's network (3 in the paper).
    ``D = sqrt(3) max(1 + a, c)``; ``M = sqrt(ell)`` (RR) or ``1`` (TOD);
    ``lambda = max{sqrt((ell-1)/ell), omega n + Omega}`` (the quantizer range
    ``m_i`` of the printed ``omega m n + Omega`` read as 1, the reading under
    which the stated ``omega`` interval keeps ``lambda < 1``);
    ``L0 = M D``, ``L1 = M^2 D / lambda``; ``varrho0 = 0.05``,
    ``varrho1 = varrho0 M / lambda``; ``gamma0 = sqrt(pi + varrho0 D^2)``,
    ``gamma1 = sqrt(pi + varrho1 M D^2 / lambda^2)``; ``Lbar0`` inferred from the
    printed ``rhobar`` through eq (27). No printed *result* enters: where a
    printed value differs, :func:`constants_table` shows it beside this one.
    """
    proto = _proto(protocol)
    ell = _ell(ell)
    om = w_omega_default(error_bound, zoom_omega) if w_omega is None else float(w_omega)
    lo, hi = w_omega_interval(error_bound, zoom_omega)
    if not lo < om < hi:
        v, b = fmt_pair(om, hi)
        raise ValueError(f"omega={v} must lie in (0, (1 - max Omega)/max n) = (0, {b}) with max Omega = "
                         f"{zoom_omega!r}, max n = {error_bound!r} (Section V)"
                         + ("; max Omega = 1 leaves no admissible omega" if zoom_omega >= 1 else ""))
    a, c = params.a[arm], params.c[arm]
    D = math.sqrt(3.0) * max(1.0 + a, c)
    M = math.sqrt(ell) if proto == "round-robin" else 1.0
    lam_w = w_reading_lambda("example-text", w_omega=om, error_bound=error_bound, zoom_omega=zoom_omega, ell=ell)
    lam_floor, lam = lam_w["lambda_floor"], lam_w["lambda"]
    varrho0 = _VARRHO0
    varrho1 = varrho0 * M / lam
    gamma0 = math.sqrt(_PI + varrho0 * D * D)
    gamma1 = math.sqrt(_PI + varrho1 * M * D * D / lam ** 2)
    L_bar0 = 1.0 / _RHO_BAR_PRINTED[arm] - gamma0
    return {"network": f"arm{arm + 1}", "protocol": proto, "ell": ell, "D": D, "M": M, "omega": om,
            "lambda_floor": lam_floor, "lambda": lam, "L0": M * D, "L1": M * M * D / lam, "varrho0": varrho0,
            "varrho1": varrho1, "pi": _PI, "gamma0": gamma0, "gamma1": gamma1, "L_bar0": L_bar0}


def etm_constants(protocol: str, rho_fraction: float = 0.5, params: Params = Params(),
                  allow_uncertified: bool = False, w_omega: float | None = None, error_bound: float = _N_MAX,
                  zoom_omega: float = _OMEGA_MAX, ell: int = _ELL) -> list[dict]:
    """Per arm: the constants of :func:`arm_constants` plus ``rho_bar, rho, lambda_bar`` of the ETM (eq 26-27).

    ``ell``: the number of nodes of the arm's network (``lambda`` and, for RR, ``M`` depend on it).

    ``rho = rho_fraction * rho_bar`` (the paper does not give ``rho_i``).
    ``rho_fraction >= 1`` leaves Theorem 1 (``rho_i < rho_bar_i``, eq 27) and
    is refused unless ``allow_uncertified=True``; eq (26) then does not apply
    and ``lambda_bar = lambda`` is used (marked ``"certified": False``).
    """
    proto = _proto(protocol)
    rf = float(rho_fraction)
    if not (rf >= 0.0 and math.isfinite(rf)) or (rf >= 1.0 and not allow_uncertified):
        raise ValueError(f"rho_fraction={rho_fraction!r} must lie in [0, 1) (rho_i in [0, rho_bar_i), eq 27); "
                         "pass allow_uncertified=True to go beyond Theorem 1")
    out = []
    for i in range(2):
        k = arm_constants(proto, i, w_omega=w_omega, params=params, error_bound=error_bound, zoom_omega=zoom_omega,
                          ell=ell)
        rb = rho_bar(k["L_bar0"], k["gamma0"])
        rho = rf * rb
        certified = rf < 1.0
        lb = lambda_bar(k["lambda"], rho, k["gamma0"], k["L_bar0"]) if certified else k["lambda"]
        out.append({**k, "rho_bar": rb, "rho": rho, "lambda_bar": lb, "certified": certified})
    return out


def w_reading_lambda(reading: str, *, w_omega: float | None = None, error_bound: float = _N_MAX,
                     zoom_omega: float = _OMEGA_MAX, ell: int = _ELL) -> dict:
    """The example's ``lambda_i`` formula under one reading of W: is there an admissible ``lambda_i < 1``?

    ``lambda_i = max{sqrt((ell_i-1)/ell_i), omega_i n + Omega}`` (``m_i`` read as 1,
    docs/paper-notes.md item 21). The example derives it for the text's weighted W, with
    ``omega_i`` the W's weight on the errors; eq (33)'s ``|(e_eta, e_r, mu_i)|`` weighs the
    errors with ``omega_i = 1``, which gives ``n + Omega = 1.4 >= 1``: no admissible
    ``lambda_i``, so no Theorem 1 certificate exists for that reading. Returns
    ``{"reading", "omega", "lambda_floor", "lambda", "admissible", "reason", "detail"}``;
    ``reason`` is ``None`` when admissible.
    """
    if reading == "example-text":
        om = w_omega_default(error_bound, zoom_omega) if w_omega is None else float(w_omega)
        weight = f"the text's weight omega_i = {om:g}"
    elif reading == "eq-33":
        om = 1.0
        weight = "eq (33)'s unit weight omega_i = 1 on (e_eta, e_r)"
    else:
        raise ValueError(f"w_reading={reading!r}: use one of {list(W_READINGS)}")
    floor = math.sqrt((ell - 1) / ell)
    lam = max(floor, om * error_bound + zoom_omega)
    ok = lam < 1.0
    detail = (f"lambda_i = max{{sqrt((ell_i-1)/ell_i), omega_i n + Omega}} with {weight}, n = {error_bound:g}, "
              f"Omega = {zoom_omega:g}: max{{{floor:.4g}, {om * error_bound + zoom_omega:.4g}}} = {lam:.4g}"
              + (" < 1" if ok else " >= 1, so no admissible lambda_i < 1 (Assumption 5)"))
    return {"reading": reading, "omega": om, "lambda_floor": floor, "lambda": lam, "admissible": ok,
            "reason": None if ok else f"not certified (no admissible lambda under {reading}, paper-notes 21)",
            "detail": detail}


def example_w(reading: str = "example-text", w_omega: float | None = None):
    """The example's ``W_i`` under one of :data:`W_READINGS`."""
    from ...triggers import NormW, WeightedW

    if reading == "example-text":
        return WeightedW(w_omega_default() if w_omega is None else w_omega, ("eta", "c"))
    if reading == "eq-33":
        return NormW(("eta", "r", "mu"))
    raise ValueError(f"w_reading={reading!r}: use one of {list(W_READINGS)}")


def build(protocol: str = "round-robin", trigger: str = "event", *, T: float, Delta: float,
          rho_fraction: float = 0.5, params: Params = Params(), error_bound: float = 0.8,
          quantizer_range: float = math.inf, omega: float = 0.6, mu0: float = 1.0, mu_min: float = 0.0,
          zoom_out: float | None = None, quantize: bool = True, timing: str = "constant", eps: float | None = None,
          uf_over_network: bool = True, triggers: tuple[str, str] | None = None,
          allow_uncertified: bool = False, w_reading: str = "example-text",
          w_omega: float | None = None) -> NetworkedSystem:
    """The networked example: one network per arm, three nodes each.

    Parameters
    ----------
    protocol : "round-robin" / "rr" or "try-once-discard" / "tod"
    trigger : "event" (the ETM, eq 25 with ``phi = |eta_i|^2`` and the W of ``w_reading``) or "time"
    T, Delta : float or pair of floats
        MASP and MAD of both networks (a pair gives one per network).
    rho_fraction : float
        ``rho_i = rho_fraction * rho_bar_i`` (unstated in the paper); ``>= 1``
        needs ``allow_uncertified=True`` (see :func:`etm_constants`).
    error_bound, quantizer_range : float
        ``n`` and ``m`` of every node's uniform quantizer (``n = 0.8`` as printed;
        the range is unstated, ``inf`` by default: see docs/paper-notes.md).
    omega, mu0, mu_min, zoom_out : float
        Zoom of every node (``Omega = 0.6`` as printed; ``mu0`` unstated).
    quantize : bool
        ``False`` sends exact values.
    timing, eps : str, float
        ``"constant"`` (the paper's simulation) or ``"uniform"`` with ``eps``.
    uf_over_network : bool
        ``True``: ``u_f^i`` travels with ``u_c^i`` in node ``u_i`` (the paper's
        ``F_eta`` contains ``e_f``); ``False``: it reaches the plant directly.
    triggers : pair of "event"/"time", optional
        Per-network triggers (mixing time- and event-triggered networks);
        overrides ``trigger``.
    w_reading : "example-text" or "eq-33"
        Which of Section V's two definitions of ``W_i`` the ETM uses
        (:data:`W_READINGS`, :func:`example_w`); the default is the text's
        ``omega_i |e^i_a| + |mu_i|``.
    w_omega : float, optional
        ``omega_i`` of the text's W; default the midpoint of ``(0, (1 - Omega)/n)``.
    """
    trig = (trigger, trigger) if triggers is None else tuple(triggers)
    for k, tr in enumerate(trig):
        if tr not in ("event", "time"):
            raise ValueError(f"trigger of network arm{k + 1}={tr!r}: use 'event' or 'time'")
    n_max, om_max = (error_bound, omega) if quantize else (0.0, 0.0)
    consts = etm_constants(protocol, rho_fraction, params, allow_uncertified, w_omega=w_omega, error_bound=n_max,
                           zoom_omega=om_max)
    W = example_w(w_reading, consts[0]["omega"])
    Ts = tuple(T) if isinstance(T, (tuple, list)) else (T, T)
    Ds = tuple(Delta) if isinstance(Delta, (tuple, list)) else (Delta, Delta)
    es = tuple(eps) if isinstance(eps, (tuple, list)) else (eps, eps)
    nets = []
    for i in range(2):
        a, b = 2 * i, 2 * i + 1
        q = UniformQuantizer(error_bound=error_bound, range=quantizer_range) if quantize else None
        zoom = Zoom(mu0=mu0, omega=omega, mu_min=mu_min, zoom_out=zoom_out)
        u_sig = (f"uc[{i}]", f"uf[{i}]") if uf_over_network else (f"uc[{i}]",)
        nodes = (Node(f"q{i + 1}1", (f"yp[{a}]", f"yr[{a}]"), q, zoom),
                 Node(f"q{i + 1}2", (f"yp[{b}]", f"yr[{b}]"), q, zoom),
                 Node(f"u{i + 1}", u_sig, q, zoom))
        k = consts[i]
        tg = PaperETM(gamma=k["gamma0"], rho=k["rho"], lambda_bar=k["lambda_bar"], W=W) if trig[i] == "event" \
            else TimeTriggered()
        nets.append(Network(f"arm{i + 1}", nodes, T=Ts[i], Delta=Ds[i], eps=es[i], timing=timing,
                            protocol=protocol, trigger=tg))
    return NetworkedSystem(plant=plant(params), controller=controller(params), networks=nets,
                           feedforward=feedforward(params), name="two coupled robot arms")


# -- Theorem 1 constants of the example, recomputed beside the printed ones --------------------
#: Values printed in Section V (used only for comparison, never as results).
PRINTED = {
    "round-robin": {"L_i0": (8.8860, 12.0), "L_i1": (18.8501, 25.4558), "gamma_i0": (22.9436, 30.9839),
                    "gamma_i1": (48.6706, 65.7267), "rho_bar_i": (0.0501, 0.0371), "phi_i0(0)": (1.1023, 0.8816),
                    "T_i": (0.0256, 0.0161), "Delta_i": (0.0064, 0.0026)},
    "try-once-discard": {"L_i0": (5.1303, 6.9282), "L_i1": (10.8831, 14.6969), "gamma_i0": (22.9436, 30.9839),
                         "gamma_i1": (28.1, 37.9473), "rho_bar_i": (0.0501, 0.0371),
                         "phi_i0(0)": (1.0468, 1.0468), "T_i": (0.0279, 0.02115), "Delta_i": (0.00445, 0.0032)},
}


def _match(computed, paper, rel=1e-3):
    if paper is None or computed is None:
        return None
    return bool(abs(computed - paper) <= rel * abs(paper) + 1e-12)


def constants_table(protocol: str, rho_fraction: float = 0.5, params: Params = Params(),
                    w_omega: float | None = None) -> list[dict]:
    """Every constant of the example computed from the paper's formulas, beside the printed value.

    Rows are ``{"protocol", "network", "name", "formula", "computed", "paper", "match", "used",
    "conflict"}``. ``used`` rows form the one consistent set of readings that nqcs's
    simulations and certificates use (:func:`etm_constants`). Where the printed value
    differs from the formula, a further row shows the reading that reproduces it with
    ``used = False`` and ``conflict`` saying which stated formula or value it contradicts;
    such a row never enters ``T_i``, ``Delta_i``, ``rho_bar_i`` or ``lambda_bar_i``.
    """
    proto = _proto(protocol)
    pr = PRINTED[proto]
    rows = []
    for i, k in enumerate(etm_constants(proto, rho_fraction, params, w_omega=w_omega)):
        net = k["network"]

        def row(name, formula, value, paper=None, used=True, conflict=None):
            rows.append({"protocol": proto, "network": net, "name": name, "formula": formula, "computed": value,
                         "paper": paper, "match": _match(value, paper), "used": used, "conflict": conflict})

        D, M, lam, v0 = k["D"], k["M"], k["lambda"], k["varrho0"]
        row("D_i", "sqrt(3) max(1 + a_i, c_i)", D)
        row("M_i", "sqrt(ell_i) (RR), 1 (TOD)", M)
        row("omega_i", "midpoint of (0, (1 - max Omega)/max n) (unstated)", k["omega"])
        row("lambda_i", "max{sqrt((ell_i-1)/ell_i), omega_i n + Omega} (m_i read as 1)", lam)
        lam_l1 = M * M * D / pr["L_i1"][i]
        if not _match(M * M * D / lam, pr["L_i1"][i]):
            row("lambda_i", "reading: M_i^2 D_i / printed L_i1", lam_l1, used=False,
                conflict=(f"below sqrt((ell-1)/ell) = {k['lambda_floor']:.4f}, the floor of the example's own "
                          "lambda formula (and the TOD constant of Nesic & Teel 2004); with it gamma_i1 would be "
                          f"{math.sqrt(_PI + M * M * D * D / (lam_l1 ** 2 * v0)):.4g} under the gamma reading "
                          f"below, not the printed {pr['gamma_i1'][i]}"))
        row("L_i0", "M_i D_i", k["L0"], pr["L_i0"][i])
        row("L_i1", "M_i^2 D_i / lambda_i", k["L1"], pr["L_i1"][i])
        if not rows[-1]["match"]:
            alt = math.sqrt(_ELL) * D / lam
            row("L_i1", "reading: sqrt(ell_i) D_i / lambda_i", alt, pr["L_i1"][i], used=False,
                conflict=("puts Round-Robin's M_i = sqrt(ell_i) into a TOD constant (M_i = 1 for TOD); a larger "
                          "L_i1 is valid but conservative (Assumption 6 holds for any larger L), so the formula's "
                          "value is used"))
        row("varrho_i0", "given (0.05)", v0)
        row("varrho_i1", "varrho_i0 M_i / lambda_i (printed lambda_1 read as lambda_i)", k["varrho1"])
        row("gamma_i0", "sqrt(pi_i + varrho_i0 D_i^2)", k["gamma0"], pr["gamma_i0"][i])
        row("gamma_i0", "reading: sqrt(pi_i + D_i^2 / varrho_i0)", math.sqrt(_PI + D * D / v0), pr["gamma_i0"][i],
            used=False, conflict="contradicts the printed formula gamma_i0 = sqrt(pi_i + varrho_i0 D_i^2)")
        row("gamma_i1", "sqrt(pi_i + varrho_i1 M_i D_i^2 / lambda_i^2)", k["gamma1"], pr["gamma_i1"][i])
        row("gamma_i1", "reading: sqrt(pi_i + M_i^2 D_i^2 / (lambda_i^2 varrho_i0))",
            math.sqrt(_PI + (M * D / lam) ** 2 / v0), pr["gamma_i1"][i], used=False,
            conflict="contradicts the printed formula gamma_i1 = sqrt(pi_i + varrho_i1 M_i D_i^2 / lambda_i^2)")
        row("Lbar_i0", "inferred: 1/printed rho_bar_i - gamma_i0 (not printed)", k["L_bar0"])
        row("rho_bar_i", "eq (27) with the inferred Lbar_i0 (agreement by construction)", k["rho_bar"],
            pr["rho_bar_i"][i])
        rows[-1]["match"] = None
        row("rho_i", f"{rho_fraction} rho_bar_i (unstated)", k["rho"])
        row("lambda_bar_i", "eq (26)", k["lambda_bar"])
        row("phi_i0(0)", "chosen: the printed value is used as input", pr["phi_i0(0)"][i], pr["phi_i0(0)"][i])
        rows[-1]["match"] = None
    return rows


def theorem1_inputs(protocol: str, rho_fraction: float = 0.5, params: Params = Params(),
                    w_omega: float | None = None) -> list[dict]:
    """Per arm, the keyword arguments of :class:`nqcs.design.NetworkConstants` (the ``used`` readings).

    ``phi0_0 = phi1_0`` = the printed ``phi_i0(0)``; they may lie outside the admissible
    range (the printed RR ``phi_20(0) = 0.8816 < 1``), which ``NetworkConstants`` reports.
    The protocol and ``ell_i`` are passed, so that a ``lambda_i`` below the protocol's floor
    is refused.
    """
    pr = PRINTED[_proto(protocol)]
    out = []
    for i, k in enumerate(etm_constants(protocol, rho_fraction, params, w_omega=w_omega)):
        out.append(dict(name=k["network"], L0=k["L0"], L1=k["L1"], gamma0=k["gamma0"], gamma1=k["gamma1"],
                        lam=k["lambda"], L_bar0=k["L_bar0"], varrho0=k["varrho0"], varrho1=k["varrho1"],
                        rho=k["rho"], phi0_0=pr["phi_i0(0)"][i], phi1_0=pr["phi_i0(0)"][i],
                        protocol=k["protocol"], ell=k["ell"]))
    return out


def _register_compiled():
    """Register the arms' numba twins and fused kernel (nqcs.compile.registry); see :mod:`.compiled`."""
    import sys

    from . import compiled

    compiled.register(sys.modules[__name__])


_register_compiled()
