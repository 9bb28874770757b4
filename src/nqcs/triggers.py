"""Event-triggered mechanisms: the local decision to transmit (Section IV-B, eq 25).

At every sampling instant of network ``i`` (``b_i = 0``) the trigger returns
``Gamma_i``; the sample is transmitted iff ``Gamma_i >= 0``. The paper's ETM is

    Gamma_i = (1 - 2 b_i) gamma_ib W_i^2 - (1 - b_i) rho_i lambdabar_i phi_ib(z_i)      (eq 25)

which at a sampling instant (``b_i = 0``) reads ``gamma_i0 W_i^2 - rho_i
lambdabar_i phi_i0(z_i)``. (At ``b_i = 1`` it is ``-gamma_i1 W_i^2 < 0``: the
paper never triggers between a sample and its arrival, and nqcs never
evaluates it there.) ``rho_i = 0`` gives time-triggered control.

Interface (``Trigger``)
-----------------------
``evaluate(z, e, mu, m, kappa, layout) -> float``
    ``Gamma_i`` at a sampling instant. Arguments are network-local: ``z`` the
    current values of the network's signals, ``e = zhat - z`` their
    network-induced errors, ``mu`` the zoom parameters of its nodes, ``m`` the
    stored update, ``kappa`` the transmission counter, and ``layout`` the
    :class:`nqcs.networks.NetworkLayout` that says which entry is which.

User functions for the paper's ETM: ``W(e, mu, m, kappa, b, layout) -> float``
(Assumption 5) and ``phi(z, layout) -> float`` (Assumption 7).

To add a trigger: a frozen dataclass subclass implementing ``evaluate``,
registered in ``TRIGGERS``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import PieceReturnError, check_in_range, check_nonnegative, check_positive, fmt_pair

__all__ = ["Trigger", "TimeTriggered", "PaperETM", "NormW", "WeightedW", "TrackingErrorPhi", "TRIGGERS",
           "make_trigger", "omega_interval"]

_W_CHANNELS = ("eta", "p", "r", "c", "f", "mu")
_E_CHANNELS = {"p": "yp", "r": "yr", "c": "uc", "f": "uf"}


def _channels(who, channels, allowed):
    """Validated channel names: known, non-empty, each at most once (a repeated channel would count twice)."""
    if isinstance(channels, str):
        chans = (channels,)
    else:
        try:
            chans = tuple(channels)
        except TypeError:
            raise TypeError(f"{who}: channels must be a sequence of channel names such as ('eta', 'c'), "
                            f"got {channels!r}") from None
    if not chans:
        raise ValueError(f"{who}: channels must not be empty")
    for c in chans:
        if c not in allowed:
            raise ValueError(f"{who}: unknown channel {c!r}; valid: {list(allowed)}")
    dup = sorted({c for c in chans if chans.count(c) > 1})
    if dup:
        raise ValueError(f"{who}: channel(s) {dup} given more than once in {list(chans)}; each channel enters W once")
    return chans


def _error_parts(channels, e, layout):
    parts = []
    for c in channels:
        if c == "eta":
            parts.append(layout.e_eta(e))
        elif c != "mu":
            parts.append(e[layout.channel_index[_E_CHANNELS[c]]])
    return np.concatenate(parts) if parts else np.zeros(0)


def omega_interval(network) -> tuple[float, float]:
    """The admissible weights ``omega_i`` of :class:`WeightedW` on ``network``: ``(0, (1 - max Omega) / max n)``.

    ``max Omega`` and ``max n`` run over the network's quantized nodes (zoom
    factor ``Omega^i_j`` of eq 8, error bound ``n^i_j`` of Assumption 3), as in
    Section V. A network with no quantized node has no upper limit.
    """
    om = [nd.zoom.omega for nd in network.nodes if nd.quantizer is not None]
    ns = [nd.quantizer.constants(len(nd.signals))[1] for nd in network.nodes if nd.quantizer is not None]
    if not om:
        return 0.0, math.inf
    return 0.0, (1.0 - max(om)) / max(ns)


@dataclass(frozen=True)
class NormW:
    """``W_i = |(selected parts of e_i, mu_i)|``, the Euclidean norm of a stacked vector.

    ``channels`` picks the parts: ``"eta"`` the error ``e_eta = e_p - e_r`` of
    the tracked outputs, ``"p"`` ``e_p``, ``"r"`` ``e_r``, ``"c"`` ``e_c``
    (controller output), ``"f"`` ``e_f`` (feedforward), ``"mu"`` the zoom
    parameters. The default ``("eta", "r", "mu")`` is the example's ETM, eq (33).
    """

    channels: tuple[str, ...] = ("eta", "r", "mu")
    code = 0                  # the compiled engine's W code (nqcs.kernels.fast)

    def __post_init__(self):
        object.__setattr__(self, "channels", _channels("NormW", self.channels, _W_CHANNELS))

    def __call__(self, e, mu, m, kappa, b, layout) -> float:
        s2 = float(np.sum(_error_parts(self.channels, e, layout) ** 2))
        if "mu" in self.channels:
            s2 += float(np.sum(np.asarray(mu, dtype=float) ** 2))
        return math.sqrt(s2)


@dataclass(frozen=True)
class WeightedW:
    """``W_i = omega_i |selected parts of e_i| + |mu_i|``: the example's W as defined in Section V's text.

    Section V defines ``W_i := omega_i |e^i_a| + |mu_i|`` with ``e_a = (e_eta, e_c)``
    (Section IV) and ``omega_i in (0, (1 - max_j Omega^i_j) / max_j n^i_j)``; eq (33)
    writes ``|(e_eta, e_r, mu)|`` instead (:class:`NormW`). Both are available and
    ``nqcs reproduce`` runs both (docs/paper-notes.md).

    Parameters
    ----------
    omega : float
        ``omega_i > 0``; checked against the network it is used on (the
        interval of :func:`omega_interval`) when the :class:`~nqcs.Network` is built.
    channels : tuple of str
        The error parts, as in :class:`NormW` but without ``"mu"`` (``|mu_i|``
        is always added). Default ``("eta", "c")``: ``e_a = (e_eta, e_c)``.
    """

    omega: float
    channels: tuple[str, ...] = ("eta", "c")
    code = 1                  # the compiled engine's W code (nqcs.kernels.fast)

    def __post_init__(self):
        object.__setattr__(self, "omega", check_positive("WeightedW", "omega", self.omega))
        object.__setattr__(self, "channels", _channels("WeightedW", self.channels, tuple(_W_CHANNELS[:-1])))

    def check_network(self, network) -> None:
        """Raise ``ValueError`` unless ``omega`` lies in the network's admissible interval (Section V)."""
        lo, hi = omega_interval(network)
        if not lo < self.omega < hi:
            v, b = fmt_pair(self.omega, hi)
            raise ValueError(f"network '{network.name}': trigger.W.omega = {v} must lie in "
                             f"(0, (1 - max_j Omega_j) / max_j n_j) = ({lo:g}, {b}) (Section V)"
                             + ("; a quantized node with Omega = 1 leaves no admissible omega" if hi <= 0 else ""))

    def __call__(self, e, mu, m, kappa, b, layout) -> float:
        err = _error_parts(self.channels, e, layout)
        return self.omega * math.sqrt(float(err @ err)) + math.sqrt(float(np.sum(np.asarray(mu, dtype=float) ** 2)))


@dataclass(frozen=True)
class TrackingErrorPhi:
    """``phi_i(z_i) = |eta_i|^2``: the squared local tracking error ``y_p^i - y_r^i`` (eq 33)."""

    code = 0                  # the compiled engine's phi code (nqcs.kernels.fast)

    def __call__(self, z, layout) -> float:
        eta = layout.eta(z)
        return float(eta @ eta)


def _python(fn):
    """The Python function of a numba dispatcher (the reference engine runs that), else ``fn``."""
    return fn.py_func if type(fn).__module__.startswith("numba.") and callable(getattr(fn, "py_func", None)) else fn


def _call_piece(fn, args, layout):
    """``fn(*args, layout)``; an @njit ``fn``: its Python function, given the layout as the compiled engine
    gives it (a PackedLayout: numba cannot type the reference engine's NetworkLayout, which a compiled helper
    of the piece would receive)."""
    py = _python(fn)
    if py is fn:
        return fn(*args, layout)
    got = _PACKED.get(id(layout))
    if got is None or got[0] is not layout:
        from .compile.layout import pack_layout

        if len(_PACKED) >= 64:             # (not compile.memo.Memo: this module sits below the compile package)
            _PACKED.clear()
        got = _PACKED[id(layout)] = (layout, pack_layout(layout))
    return py(*args, got[1])


_PACKED: dict = {}     # id(NetworkLayout) -> (the layout, kept alive, its PackedLayout)


def _check_call(where: str, fn, params: str) -> None:
    """Raise ``TypeError`` naming ``fn`` and its signature unless it accepts ``params`` as positional arguments
    (a function whose signature Python cannot tell, a builtin for one, is left to its first call)."""
    import inspect

    try:
        # the signature of what is called: a decorator's wrapper, not the function it wraps (follow_wrapped)
        sig = inspect.signature(_python(fn), follow_wrapped=False)
    except Exception:  # noqa: BLE001 - no signature Python can tell (a builtin, an odd __signature__)
        return
    n = len(params.split(","))
    try:
        sig.bind(*range(n))
    except TypeError as err:
        name = getattr(fn, "__qualname__", None) or type(fn).__name__
        raise TypeError(f"{where} {name}{sig} cannot be called as ({params}): {err}") from None


class Trigger:
    """Base class; see the module docstring."""

    name = "trigger"
    code = -1

    def evaluate(self, z, e, mu, m, kappa, layout) -> float:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class TimeTriggered(Trigger):
    """Transmit at every sampling instant (``Gamma = +inf``)."""

    name = "time"
    code = 0

    def evaluate(self, z, e, mu, m, kappa, layout):
        return math.inf


@dataclass(frozen=True)
class PaperETM(Trigger):
    """The paper's ETM at a sampling instant: ``Gamma = gamma W^2 - rho * lambda_bar * phi`` (eq 25).

    Parameters
    ----------
    gamma : float
        ``gamma_i0 > 0`` (Assumption 7).
    rho : float
        ``rho_i >= 0``; Theorem 1 needs ``rho_i < rhobar_i`` (eq 27), which
        :mod:`nqcs.design` computes. ``0`` is time-triggered.
    lambda_bar : float
        ``lambdabar_i`` of eq (26), in ``[0, 1)``.
    W, phi : callables
        ``W(e, mu, m, kappa, b, layout)`` and ``phi(z, layout)``; defaults are
        eq (33)'s: ``NormW()`` = ``|(e_eta, e_r, mu_i)|`` and ``TrackingErrorPhi()``. Section V's
        text defines W a second way, ``omega_i |(e_eta, e_c)| + |mu_i|`` (``WeightedW``), which
        the robot-arm example runs as its primary reading beside this one (README,
        docs/paper-notes.md): pass ``W=WeightedW(omega, ...)`` for it.
    """

    gamma: float
    rho: float
    lambda_bar: float
    W: Callable = field(default_factory=NormW)
    phi: Callable = field(default_factory=TrackingErrorPhi)
    name = "paper-etm"
    code = 1

    def __post_init__(self):
        object.__setattr__(self, "gamma", check_positive("trigger 'paper-etm'", "gamma", self.gamma))
        object.__setattr__(self, "rho", check_nonnegative("trigger 'paper-etm'", "rho", self.rho))
        object.__setattr__(self, "lambda_bar", check_in_range("trigger 'paper-etm'", "lambda_bar", self.lambda_bar,
                                                              0.0, 1.0, hi_open=True))
        for attr, params in (("W", "e, mu, m, kappa, b, layout"), ("phi", "z, layout")):
            fn = getattr(self, attr)
            if not callable(fn):
                raise TypeError(f"trigger 'paper-etm': {attr} must be callable, got {fn!r}")
            _check_call(f"trigger 'paper-etm': {attr}", fn, params)

    def check_network(self, network) -> None:
        """Let ``W`` check itself against the network it is used on (e.g. :meth:`WeightedW.check_network`)."""
        check = getattr(self.W, "check_network", None)
        if check is not None:
            check(network)

    def evaluate(self, z, e, mu, m, kappa, layout):
        w = _call_piece(self.W, (e, mu, m, kappa, 0), layout)
        ph = _call_piece(self.phi, (z,), layout)
        for what, v in (("W", w), ("phi", ph)):
            if isinstance(v, (bool, np.bool_)):
                raise PieceReturnError(f"trigger 'paper-etm': {what} returned the bool {v!r}; it must return a "
                                       "number (Assumptions 5 and 7)")
            if not (isinstance(v, (float, int, np.floating, np.integer))
                    or (isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "fiu")):
                fn = self.W if what == "W" else self.phi
                name = getattr(fn, "__qualname__", None) or type(fn).__name__
                raise PieceReturnError(f"trigger 'paper-etm': {what} {name} returned {v!r}; it must return one "
                                       "number")
        gamma = self.gamma * w * w - self.rho * self.lambda_bar * ph    # eq (25), b_i = 0
        try:
            finite = math.isfinite(float(w)) and math.isfinite(float(ph))
        except (TypeError, ValueError):
            return gamma                        # not a number: the engine names the fault
        return gamma if finite else math.nan    # W, phi map into [0, inf) (Assumptions 5, 7): inf decides nothing


TRIGGERS = {"time": TimeTriggered, "time-triggered": TimeTriggered}


def make_trigger(spec) -> Trigger:
    """A trigger from a name (``"time"``) or an instance (e.g. :class:`PaperETM`)."""
    if isinstance(spec, Trigger):
        return spec
    if isinstance(spec, str):
        if spec in TRIGGERS:
            return TRIGGERS[spec]()
        if spec in ("paper-etm", "event"):
            raise ValueError(f"trigger {spec!r} needs its constants: give PaperETM(gamma=..., rho=..., lambda_bar=...)")
        raise ValueError(f"unknown trigger {spec!r}; valid names: {sorted(TRIGGERS)} or a PaperETM instance")
    raise TypeError(f"trigger must be a Trigger or one of {sorted(TRIGGERS)}, got {spec!r}")
