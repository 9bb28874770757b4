"""Turn a :class:`NetworkedSystem` into the flat description the kernels run.

This is the only module that sees both the model and the kernels. It fixes
the array conventions once:

* continuous state ``x = (x_p, x_r, x_c)``;
* full signal vector ``z = (y_p, y_r, u_f, u_c)`` (see :mod:`nqcs.networks`);
* zoom parameters ``mu``: one entry per node, networks in order, nodes in order;
* per network: the global indices of its signals, node slices, components.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..networks import NetworkedSystem, NetworkLayout, Network
from ..systems import LinearMap
from .memo import Memo

__all__ = ["NetSpec", "Model", "compile_model"]


@dataclass(frozen=True, eq=False)
class NetSpec:
    """Everything a kernel needs about one network."""

    index: int
    network: Network
    layout: NetworkLayout
    gidx: np.ndarray          # global indices of z_i in the full signal vector
    mu_offset: int            # first entry of this network's nodes in mu
    quantizers: tuple
    zooms: tuple

    @property
    def n_nodes(self) -> int:
        return len(self.layout.node_slices)


@dataclass(frozen=True, eq=False)
class Model:
    """A compiled networked system (kernel input)."""

    system: NetworkedSystem
    n_p: int
    n_r: int
    n_c: int
    n_y: int
    n_u: int
    n_z: int
    n_mu: int
    mask: np.ndarray          # networked entries of the full signal vector
    nets: tuple
    state_labels: tuple
    signal_labels: tuple
    mu_labels: tuple

    @property
    def n_x(self) -> int:
        return self.n_p + self.n_r + self.n_c

    @property
    def slices(self):
        """Slices of y_p, y_r, u_f, u_c in the full signal vector."""
        ny, nu = self.n_y, self.n_u
        return slice(0, ny), slice(ny, 2 * ny), slice(2 * ny, 2 * ny + nu), slice(2 * ny + nu, 2 * ny + 2 * nu)


def compile_model(system: NetworkedSystem) -> Model:
    """Flatten ``system``; check every callable's output shape once at ``t = 0``."""
    if not isinstance(system, NetworkedSystem):
        raise TypeError(f"system must be a NetworkedSystem, got {system!r}")
    p, r, c, ff = system.plant, system.reference, system.controller, system.feedforward
    mask = np.zeros(system.n_z, dtype=bool)
    nets, off, mu_labels = [], 0, []
    for i, (net, lay) in enumerate(zip(system.networks, system.layouts)):
        mask[lay.global_index] = True
        nets.append(NetSpec(index=i, network=net, layout=lay, gidx=lay.global_index, mu_offset=off,
                            quantizers=tuple(nd.quantizer for nd in net.nodes),
                            zooms=tuple(nd.zoom for nd in net.nodes)))
        mu_labels.extend(f"{net.name}.{nd.name}" for nd in net.nodes)
        off += len(net.nodes)
    labels = (tuple(f"x_p.{n}" for n in p.state_names) + tuple(f"x_r.{n}" for n in r.state_names)
              + tuple(f"x_c.{n}" for n in c.state_names))
    model = Model(system=system, n_p=p.n_states, n_r=r.n_states, n_c=c.n_states, n_y=system.n_y,
                  n_u=system.n_u, n_z=system.n_z, n_mu=off, mask=mask, nets=tuple(nets),
                  state_labels=labels, signal_labels=system.signal_labels(), mu_labels=tuple(mu_labels))
    # one call of every function with zeros, to report a shape error at once and by name
    e = np.empty(0)
    p.check("plant", 0.0, np.zeros(p.n_states), np.zeros(p.n_inputs))
    r.check("reference", 0.0, np.zeros(r.n_states), np.zeros(r.n_inputs))
    ff.check("feedforward", 0.0, e, np.zeros(r.n_states))
    c.check("controller", 0.0, np.zeros(c.n_states), np.zeros(2 * system.n_y))
    _check_output_ignores_input("plant", p)
    if r is not p:
        _check_output_ignores_input("reference", r)
    return model


def _check_output_ignores_input(role: str, s) -> None:
    """eq (2)-(3): ``y = g(x)``. Both engines call the output with ``u = 0``, so an output that reads ``u``
    would lose its feedthrough without a word: probe it once with ``u = 1`` and a random ``u``.

    The probes run at ``t = 0`` and ``x = 0``, then at ``x = 1`` when the output is defined, finite and
    repeatable there (a function that fails or draws noise away from the origin is not refused for it).
    A :class:`~nqcs.systems.LinearMap` output is skipped: its ``N != 0`` is refused when the system is built.
    """
    if s.n_inputs == 0 or isinstance(s.output, LinearMap):
        return
    key = _probe_key(s)
    if key is not None and key in _PROBED:
        return
    _probe(role, s)
    if key is not None:
        _PROBED.add(key)


_PROBED = Memo()    # outputs already probed (function, sizes, parameter values): each is probed once


def _probe_key(s):
    """A key for the probe of ``s``'s output: the function, the sizes and the parameters' values; ``None``
    (probe every time) when a parameter is not a plain number or a numeric array."""
    items = params_key(s.params)
    if items is None:
        return None
    try:
        return (s.output, s.n_states, s.n_inputs, items)
    except TypeError:  # pragma: no cover - an unhashable key
        return None


_DOUBLE = struct.Struct("<d").pack      # a float's bits (np.float64(v).tobytes() took 3x as long)


def params_key(params):
    """The values of ``params`` as a hashable key (numbers, numeric arrays by their bytes), or ``None``
    when one is of another kind."""
    items = []
    params = params if params is not None else {}
    if not isinstance(params, dict):
        return None
    for k, v in params.items():
        if isinstance(v, float):
            items.append((k, float, _DOUBLE(v)))      # by its bits: -0.0 is not 0.0
        elif isinstance(v, (bool, int)):
            items.append((k, type(v), v))
        elif isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
            items.append((k, v.dtype.str, v.shape, v.tobytes()))
        else:
            return None
    return tuple(items)


def _probe(role: str, s) -> None:
    where = f"{role} '{s.name}'"

    def y(x, u):
        with np.errstate(all="ignore"):
            return np.asarray(s.output(0.0, x, u, s.params), dtype=float)

    rng = np.random.default_rng(20240209)
    probes = (np.ones(s.n_inputs), rng.standard_normal(s.n_inputs))
    u0 = np.zeros(s.n_inputs)
    for k, x in enumerate((np.zeros(s.n_states), np.ones(s.n_states))[: 2 if s.n_states else 1]):
        try:
            y0 = y(x, u0)
            repeatable = np.array_equal(y0, y(x, u0), equal_nan=True)
        except Exception:  # noqa: BLE001 - x = 0 was called by check(); elsewhere the output may be undefined
            if k == 0:
                raise
            continue
        if not repeatable or (k > 0 and not np.all(np.isfinite(y0))):
            continue
        for u in probes:
            try:
                yu = y(x, u)
            except Exception as err:  # noqa: BLE001 - named below
                raise ValueError(f"{where}: output(t, x, u, params) raised {type(err).__name__} ({err}) when called "
                                 f"with u != 0; {_NO_FEEDTHROUGH}") from err
            if not np.array_equal(yu, y0, equal_nan=True):
                raise ValueError(f"{where}: output(t, x, u, params) depends on the input u (at t=0, "
                                 f"x={np.array2string(x, precision=4)}: y={np.array2string(y0, precision=4)} with "
                                 f"u=0, y={np.array2string(yu, precision=4)} with u="
                                 f"{np.array2string(u, precision=4)}); {_NO_FEEDTHROUGH}")


_NO_FEEDTHROUGH = ("the output must not depend on u: it is y = g(x) (eq 2-3) and nqcs evaluates it with u = 0, so a "
                   "feedthrough would be dropped silently. Write the output as a function of x only and move the "
                   "feedthrough into the controller (its output u_c sees the received y_p and y_r)")
