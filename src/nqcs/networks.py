"""Networks, nodes and the whole networked system of Section III.

The closed loop exchanges four signals, stacked in this order into the *full
signal vector* ``z = (y_p, y_r, u_f, u_c)`` of length ``2 n_y + 2 n_u``:

=========  ==========================================  =====================
channel    meaning                                     sent from -> to
=========  ==========================================  =====================
``yp``     plant output ``y_p``                        plant -> controller
``yr``     reference output ``y_r``                    reference -> controller
``uf``     feedforward ``u_f``                         feedforward -> plant
``uc``     feedback control ``u_c``                    controller -> plant
=========  ==========================================  =====================

A signal reference names one component: ``"yp[0]"`` (by index) or
``"yp.q11"`` (by the system's output name); ``"yp"`` alone means every
component of the channel. Each network ``i`` carries the signals of its nodes,
``z_i``; each component travels over at most one network, and a component
sent over no network reaches its destination directly (its network-induced
error is zero). The reference always receives ``u_f`` directly; the plant
receives ``u^ = u_c^ + u_f^``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import check_in_range
from .protocols import Protocol, make_protocol
from .quantizers import Quantizer, Zoom, make_quantizer
from .systems import LinearMap, System
from .timing import Bounds, TimingLaw, make_law
from .triggers import Trigger, make_trigger

__all__ = ["CHANNELS", "Node", "Network", "NetworkedSystem", "NetworkLayout"]

#: Channel names in the order of the full signal vector.
CHANNELS = ("yp", "yr", "uf", "uc")
_REF = re.compile(r"^(yp|yr|uf|uc)(?:\[(\d+)\]|\.(.+))?$")


@dataclass(frozen=True)
class Node:
    """A group of signals that accesses its network together, with its quantizer and zoom.

    Parameters
    ----------
    name : str
    signals : sequence of str
        Signal references, e.g. ``("yp[0]", "yr[0]")``.
    quantizer : Quantizer or None
        ``None`` (default) is no quantization; such a node has no zoom
        parameter (its ``mu`` is 0 throughout and does not enter ``W_i``).
    zoom : Zoom
        ``mu0`` and ``Omega`` of this node (eq 6-8).
    """

    name: str
    signals: Sequence[str]
    quantizer: Quantizer | None = None
    zoom: Zoom = field(default_factory=Zoom)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"node name must be a non-empty string, got {self.name!r}")
        sig = (self.signals,) if isinstance(self.signals, str) else tuple(self.signals)
        if not sig:
            raise ValueError(f"node '{self.name}': signals must not be empty")
        for s in sig:
            if not isinstance(s, str):
                raise TypeError(f"node '{self.name}': signal references are strings like 'yp[0]', got {s!r}")
        object.__setattr__(self, "signals", sig)
        object.__setattr__(self, "quantizer", make_quantizer(self.quantizer))
        if not isinstance(self.zoom, Zoom):
            raise TypeError(f"node '{self.name}': zoom must be a Zoom, got {self.zoom!r}")


@dataclass(frozen=True)
class Network:
    """One of the ``N`` independent, asynchronous networks (Assumptions 1-2).

    Parameters
    ----------
    name : str
    nodes : sequence of Node
        ``ell_i >= 1`` nodes; their signals must be disjoint.
    T : float
        MASP: sampling intervals are at most ``T``.
    Delta : float
        MAD: delays are at most ``min(Delta, h)``.
    eps : float, optional
        Minimal sampling interval, ``0 < eps < T`` (needed by random timing).
    timing : str or TimingLaw
        ``"constant"`` (intervals ``T``, delays ``Delta``), ``"uniform"``, or a law.
    protocol : str or Protocol
        ``"round-robin"`` / ``"try-once-discard"`` or an instance.
    trigger : str or Trigger
        ``"time"`` or e.g. :class:`nqcs.PaperETM`.
    tau0 : float
        Initial timer ``tau_i(0, 0)`` in ``[0, T]``: the first sampling instant
        is ``max(h_1 - tau0, 0)``. Default 0: the first sample comes after one
        interval.
    """

    name: str
    nodes: Sequence[Node]
    T: float
    Delta: float = 0.0
    eps: float | None = None
    timing: str | TimingLaw = "constant"
    protocol: str | Protocol = "round-robin"
    trigger: str | Trigger = "time"
    tau0: float = 0.0

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"network name must be a non-empty string, got {self.name!r}")
        where = f"network '{self.name}'"
        nodes = tuple(self.nodes)
        if not nodes:
            raise ValueError(f"{where}: needs at least one node")
        for nd in nodes:
            if not isinstance(nd, Node):
                raise TypeError(f"{where}: nodes must be Node objects, got {nd!r}")
        names = [nd.name for nd in nodes]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ValueError(f"{where}: duplicate node names {sorted(dup)}")
        object.__setattr__(self, "nodes", nodes)
        b = Bounds(T=self.T, Delta=self.Delta, eps=self.eps, where=where)
        object.__setattr__(self, "T", b.T)
        object.__setattr__(self, "Delta", b.Delta)
        object.__setattr__(self, "eps", b.eps)
        law = make_law(self.timing)
        law.check(b, where)
        object.__setattr__(self, "timing", law)
        object.__setattr__(self, "protocol", make_protocol(self.protocol))
        object.__setattr__(self, "trigger", make_trigger(self.trigger))
        check = getattr(self.trigger, "check_network", None)
        if check is not None:
            check(self)                     # e.g. WeightedW's omega against this network's Omega and n
        object.__setattr__(self, "tau0", check_in_range(where, "tau0", self.tau0, 0.0, b.T))

    @property
    def bounds(self) -> Bounds:
        """Assumption 2's bounds of this network."""
        return Bounds(T=self.T, Delta=self.Delta, eps=self.eps, where=f"network '{self.name}'")


class NetworkLayout:
    """Which entry of a network's local vectors is which signal (built by :class:`NetworkedSystem`).

    Attributes
    ----------
    signals : tuple of str
        Canonical names (``"yp[0]"``) of the local entries, node by node.
    global_index : ndarray of int
        Position of each local entry in the full signal vector.
    node_slices : list of slice
        Local entries of each node.
    channel_index : dict
        Channel name -> local indices of that channel's entries.
    yp, yr, uf, uc : ndarray of int
        The same local indices, one attribute per channel (``e[layout.uc]`` is ``e_c``).
    eta_p, eta_r : ndarray of int
        For each output component with an end on this network, the local index of its
        ``y_p`` and ``y_r`` entry (``-1`` where that end is not on this network).
    pair_p, pair_r : ndarray of int
        The local indices of the output components with both ends on this network.
    node_lo, node_hi : ndarray of int
        Node ``l`` holds the local entries ``node_lo[l]:node_hi[l]``.

    A user ``W``, ``phi``, trigger or protocol that reads only these array attributes (and
    :func:`nqcs.e_eta` / :func:`nqcs.eta`) runs in the compiled engine too, where ``layout`` is a
    :class:`nqcs.compile.layout.PackedLayout` with the same fields.
    """

    def __init__(self, name, node_names, entries, n_y, n_u):
        # entries: list per node of (channel, component) pairs
        self.name = name
        self.node_names = tuple(node_names)
        offs = {"yp": 0, "yr": n_y, "uf": 2 * n_y, "uc": 2 * n_y + n_u}
        flat, slices, start = [], [], 0
        for node in entries:
            flat.extend(node)
            slices.append(slice(start, start + len(node)))
            start += len(node)
        self.signals = tuple(f"{c}[{k}]" for c, k in flat)
        self.global_index = np.array([offs[c] + k for c, k in flat], dtype=np.intp)
        self.node_slices = slices
        self.node_dims = np.array([s.stop - s.start for s in slices], dtype=np.intp)
        self.channel_index = {c: np.array([i for i, (cc, _) in enumerate(flat) if cc == c], dtype=np.intp)
                              for c in CHANNELS}
        local = {(c, k): i for i, (c, k) in enumerate(flat)}
        ks = sorted({k for c, k in flat if c in ("yp", "yr")})
        self._eta_p = np.array([local.get(("yp", k), -1) for k in ks], dtype=np.intp)
        self._eta_r = np.array([local.get(("yr", k), -1) for k in ks], dtype=np.intp)
        pairs = [(local[("yp", k)], local[("yr", k)]) for k in ks if ("yp", k) in local and ("yr", k) in local]
        self.pair_p = np.array([p for p, _ in pairs], dtype=np.intp)
        self.pair_r = np.array([r for _, r in pairs], dtype=np.intp)
        # the same index arrays under the names a compiled user function sees (nqcs.compile.layout.PackedLayout)
        self.yp, self.yr, self.uf, self.uc = (self.channel_index[c] for c in CHANNELS)
        self.eta_p, self.eta_r = self._eta_p, self._eta_r
        self.node_lo = np.array([s.start for s in slices], dtype=np.intp)
        self.node_hi = np.array([s.stop for s in slices], dtype=np.intp)

    def __len__(self):
        return len(self.signals)

    def e_eta(self, e: np.ndarray) -> np.ndarray:
        """``e_eta = e_p - e_r`` over the output components this network carries (absent part: 0)."""
        ep = np.where(self._eta_p >= 0, e[np.maximum(self._eta_p, 0)], 0.0)
        er = np.where(self._eta_r >= 0, e[np.maximum(self._eta_r, 0)], 0.0)
        return ep - er

    def eta(self, z: np.ndarray) -> np.ndarray:
        """The local tracking error ``y_p[k] - y_r[k]`` for the components with both ends on this network."""
        return z[self.pair_p] - z[self.pair_r]


def _resolve(ref: str, where: str, names: dict[str, tuple[str, ...]]) -> list[tuple[str, int]]:
    m = _REF.match(ref)
    if not m:
        raise ValueError(f"{where}: signal reference {ref!r} is not of the form 'yp[0]', 'yp.name' or 'yp' "
                         f"(channels: {list(CHANNELS)})")
    ch, idx, nm = m.group(1), m.group(2), m.group(3)
    chan_names = names[ch]
    if idx is None and nm is None:
        if not chan_names:
            raise ValueError(f"{where}: channel {ch!r} has no components")
        return [(ch, k) for k in range(len(chan_names))]
    if idx is not None:
        k = int(idx)
        if k >= len(chan_names):
            raise ValueError(f"{where}: signal {ref!r} is out of range; channel {ch!r} has {len(chan_names)} "
                             f"components")
        return [(ch, k)]
    if nm not in chan_names:
        raise ValueError(f"{where}: signal {ref!r} unknown; channel {ch!r} has names {list(chan_names)}")
    return [(ch, chan_names.index(nm))]


def _static_zero(t, x, u, params):
    return np.zeros(params["n"])


def default_feedforward(reference, n_u):
    """``u_f = 0``: the feedforward of a model that gives none."""
    return System(n_states=0, n_inputs=reference.n_states, n_outputs=n_u, output=_static_zero, params={"n": n_u},
                  name="zero feedforward")


def part_problems(plant, controller, reference, feedforward=None) -> list[str]:
    """Every way the plant, controller, reference and feedforward do not fit together (empty when they do).

    The rules of :class:`NetworkedSystem`, one definition for it and for scenario files (which report
    them all in one pass).
    """
    p, c, ref, ff = plant, controller, reference, feedforward
    out = []
    for role, obj in (("plant", p), ("reference", ref)):
        # eq (2)-(3): y = g(x); nqcs evaluates the output without the input, so a feedthrough would be dropped
        if isinstance(obj.output, LinearMap) and np.any(obj.output.N != 0):
            out.append(f"{role} '{obj.name}': a feedthrough D != 0 is not supported: the output is "
                       "y = g(x) (eq 2-3) and nqcs evaluates it without the input; give D = 0, or "
                       "add the feedthrough to the controller")
    ny, nu = p.n_outputs, p.n_inputs
    if ref.n_outputs != ny or ref.n_inputs != nu:
        out.append(f"reference '{ref.name}': has {ref.n_inputs} inputs / {ref.n_outputs} outputs, "
                   f"the plant has {nu} / {ny}")
    if c.n_inputs != 2 * ny:
        out.append(f"controller '{c.name}': n_inputs={c.n_inputs}, expected 2*n_y={2 * ny} "
                   "(the stacked (y_p^, y_r^))")
    if c.n_outputs != nu:
        out.append(f"controller '{c.name}': n_outputs={c.n_outputs}, expected the plant's n_inputs={nu}")
    if ff is not None:
        if ff.n_states != 0:
            out.append(f"feedforward '{ff.name}': must be static (n_states=0), got n_states={ff.n_states}")
        if ff.n_inputs != ref.n_states or ff.n_outputs != nu:
            out.append(f"feedforward '{ff.name}': input must be x_r ({ref.n_states}) and output u_f ({nu}), "
                       f"got {ff.n_inputs} / {ff.n_outputs}")
    return out


@dataclass(frozen=True, eq=False)
class NetworkedSystem:
    """The whole model of Section III: plant, reference, controller, feedforward and networks.

    Parameters
    ----------
    plant : System or control.StateSpace
        ``x_p' = f_p(x_p, u)``, ``y_p = g_p(x_p)`` (a python-control ``StateSpace``
        is converted with :meth:`System.from_statespace`; so are ``reference``
        and ``controller``).
    controller : System
        Input ``(y_p^, y_r^)`` (length ``2 n_y``), output ``u_c`` (length ``n_u``).
    networks : sequence of Network
        ``N >= 1`` networks; their signals must be disjoint (a partition of
        the networked signals).
    reference : System, optional
        Defaults to the plant itself (``x_r' = f_p(x_r, u_f)``, eq 3).
    feedforward : System, optional
        Static system, input ``x_r``, output ``u_f``; defaults to ``u_f = 0``.
    name : str
    """

    plant: System
    controller: System
    networks: Sequence[Network]
    reference: System | None = None
    feedforward: System | None = None
    name: str = "nqcs"

    def __getstate__(self):
        # what simulate() keeps of this system between calls (nqcs.simulate._reused) is not part of it: a copy
        # or a pickle (a batch's workers, a study's store) carries the description only
        state = dict(self.__dict__)
        state.pop("_nqcs_reused", None)
        return state

    def __post_init__(self):
        for role in ("plant", "controller", "reference"):      # python-control StateSpace objects are welcome
            obj = getattr(self, role)
            if obj is not None and not isinstance(obj, System) and all(hasattr(obj, k) for k in "ABCD"):
                object.__setattr__(self, role, System.from_statespace(obj, name=role))
        for role in ("plant", "controller"):
            if not isinstance(getattr(self, role), System):
                raise TypeError(f"{role} must be a System, got {getattr(self, role)!r}")
        p, c = self.plant, self.controller
        ref = p if self.reference is None else self.reference
        if not isinstance(ref, System):
            raise TypeError(f"reference must be a System, got {ref!r}")
        object.__setattr__(self, "reference", ref)
        ny, nu = p.n_outputs, p.n_inputs
        ff = self.feedforward
        if ff is not None and not isinstance(ff, System):
            raise TypeError(f"feedforward must be a System, got {ff!r}")
        problems = part_problems(p, c, ref, ff)
        if problems:
            raise ValueError(problems[0])
        ff = ff if ff is not None else default_feedforward(ref, nu)
        object.__setattr__(self, "feedforward", ff)
        nets = tuple(self.networks) if not isinstance(self.networks, Network) else (self.networks,)
        if not nets:
            raise ValueError("networks: need at least one network (N >= 1, Assumption 1)")
        for n in nets:
            if not isinstance(n, Network):
                raise TypeError(f"networks must be Network objects, got {n!r}")
        nn = [n.name for n in nets]
        dup = {x for x in nn if nn.count(x) > 1}
        if dup:
            raise ValueError(f"networks: duplicate network names {sorted(dup)}")
        object.__setattr__(self, "networks", nets)
        names = {"yp": p.output_names, "yr": ref.output_names, "uf": ff.output_names, "uc": c.output_names}
        owner: dict[tuple[str, int], str] = {}
        layouts = []
        for net in nets:
            entries = []
            for nd in net.nodes:
                where = f"network '{net.name}', node '{nd.name}'"
                comps = []
                for ref_s in nd.signals:
                    for key in _resolve(ref_s, where, names):
                        if key in owner:
                            raise ValueError(f"{where}: signal '{key[0]}[{key[1]}]' is already carried by "
                                             f"{owner[key]} (nodes must partition the signals)")
                        owner[key] = where
                        comps.append(key)
                entries.append(comps)
            layouts.append(NetworkLayout(net.name, [nd.name for nd in net.nodes], entries, ny, nu))
        object.__setattr__(self, "_layouts", tuple(layouts))

    # -- structure ---------------------------------------------------------------------
    @property
    def layouts(self) -> tuple[NetworkLayout, ...]:
        """One :class:`NetworkLayout` per network."""
        return self._layouts

    @property
    def n_y(self) -> int:
        return self.plant.n_outputs

    @property
    def n_u(self) -> int:
        return self.plant.n_inputs

    @property
    def n_z(self) -> int:
        """Length of the full signal vector ``(y_p, y_r, u_f, u_c)``."""
        return 2 * self.n_y + 2 * self.n_u

    def signal_names(self) -> tuple[str, ...]:
        """Canonical names of the full signal vector, e.g. ``"yp[0]"``."""
        return tuple(f"{c}[{k}]" for c, n in zip(CHANNELS, (self.n_y, self.n_y, self.n_u, self.n_u))
                     for k in range(n))

    def signal_labels(self) -> tuple[str, ...]:
        """Human names of the full signal vector, e.g. ``"yp.q11"``."""
        out = []
        for c, sysm in zip(CHANNELS, (self.plant, self.reference, self.feedforward, self.controller)):
            out.extend(f"{c}.{n}" for n in sysm.output_names)
        return tuple(out)
