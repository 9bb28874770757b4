"""Time-scheduling protocols (Section III-C): which node of a network transmits.

At every sampling instant of network ``i`` the protocol grants access to one
node ``l`` of its ``ell_i`` nodes; only that node's entries of the
network-induced error ``e_i`` are updated (the protocol ``h_z^i(kappa_i, e_i)``
of eq 10-11).

Interface (``Protocol``)
------------------------
``init_state(n_nodes) -> state``
    protocol state at ``t = 0`` (``None`` for the paper's protocols);
``select(state, kappa, node_errors) -> (node, state)``
    the 0-based node granted access, given the counter ``kappa_i`` of
    successful transmissions so far and ``node_errors[k] = |e^i_k|``, the
    norm of each node's network-induced error at the sampling instant.

Your own protocol is a subclass implementing ``select`` (and ``init_state`` if it keeps a state),
passed as ``Network(..., protocol=MyProtocol())``; the compiled engine compiles it (docs/engine.md).
A protocol shipped with nqcs is also registered in ``PROTOCOLS`` (its name, for scenario files);
the conformance tests in ``tests/helpers.py`` pick it up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Protocol", "RoundRobin", "TryOnceDiscard", "PROTOCOLS", "make_protocol"]


class Protocol:
    """Base class; see the module docstring."""

    name = "protocol"
    code = -1  # integer code used by compiled kernels; -1: user protocol

    def init_state(self, n_nodes: int):
        return None

    def select(self, state, kappa: int, node_errors: np.ndarray):  # pragma: no cover - interface
        raise NotImplementedError

    def checked_select(self, state, kappa: int, node_errors: np.ndarray):
        """:meth:`select`, with its answer checked: an integer node index in ``0 .. ell_i - 1``.

        The engines call this; a protocol returning ``True``, ``-1`` or ``ell_i`` is an error
        naming it, never a node chosen by accident.
        """
        out = self.select(state, kappa, node_errors)
        try:
            node, new_state = out
        except (TypeError, ValueError):
            raise TypeError(f"protocol {type(self).__name__}: select must return (node, state), got {out!r}") from None
        n = len(node_errors)
        if isinstance(node, (bool, np.bool_)) or not isinstance(node, (int, np.integer)) or not 0 <= node < n:
            raise ValueError(invalid_node_message(self, node, n))
        return int(node), new_state


def invalid_node_message(protocol, node, n) -> str:
    """The error for a protocol that chose no valid node (both engines)."""
    return (f"protocol {type(protocol).__name__}: select returned node {node!r}; expected an integer in 0..{n - 1} "
            f"(0-based, the network has {n} nodes)")


@dataclass(frozen=True)
class RoundRobin(Protocol):
    """Round-Robin [Nesic & Teel 2004]: node ``kappa mod ell`` (0-based).

    The paper's ``Psi_l(kappa) = I`` iff ``kappa = l + j*ell`` (1-based ``l``)
    leaves ``kappa = 0`` without a node; nqcs reads it as "the (kappa+1)-th
    successful transmission goes to node ``kappa mod ell``", so the first
    transmission goes to the first node and every node transmits exactly once
    in every ``ell`` consecutive successful transmissions (docs/paper-notes.md).
    The pointer advances only with successful transmissions (``kappa``).
    """

    name = "round-robin"
    code = 0

    def select(self, state, kappa, node_errors):
        return int(kappa) % len(node_errors), state


@dataclass(frozen=True)
class TryOnceDiscard(Protocol):
    """Try-Once-Discard [Walsh et al. 2002]: the node with the largest ``|e^i_k|``.

    Ties go to the smallest index, as in the paper's ``min argmax``.
    """

    name = "try-once-discard"
    code = 1

    def select(self, state, kappa, node_errors):
        return int(np.argmax(node_errors)), state


PROTOCOLS = {"round-robin": RoundRobin, "rr": RoundRobin, "try-once-discard": TryOnceDiscard, "tod": TryOnceDiscard}


def make_protocol(spec) -> Protocol:
    """A protocol from a name (``"round-robin"``/``"rr"``, ``"try-once-discard"``/``"tod"``) or an instance."""
    if isinstance(spec, Protocol):
        return spec
    if isinstance(spec, str):
        try:
            return PROTOCOLS[spec.lower()]()
        except KeyError:
            raise ValueError(f"unknown protocol {spec!r}; valid names: {sorted(PROTOCOLS)}") from None
    raise TypeError(f"protocol must be a Protocol or one of {sorted(PROTOCOLS)}, got {spec!r}")
