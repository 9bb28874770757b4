"""The registry of compiled twins: one place where a Python piece is paired with its numba form.

Two kinds of entries:

* :class:`Twin`: a Python callable ``f(t, x, u, params)`` (a system's dynamics or output) and
  its numba twin with the same signature, plus ``pack(params)`` giving the twin's ``params``
  argument (a tuple of arrays). :func:`nqcs.compile.pack.prepare` uses it in the generic kernel.
* :class:`FlowTwin`: a whole model recognised by ``match(model)`` (for example the paper's
  robot arms, whose fused flow map avoids the generic per-piece calls) with its numba flow map
  ``rhs(t, x, zhat, mask, P, dx, z, cin)``, signal map ``signals(t, x, zhat, mask, P, z, cin)``
  and ``pack(model)``; :mod:`nqcs.kernels.generated` builds its cached kernel. The first
  registered match wins.

Entries are keyed by the Python function object (identity, never ``id()``), so a function that
is garbage collected cannot be confused with a new one at the same address.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

__all__ = ["Twin", "FlowTwin", "register_twin", "twin_of", "register_flow", "flow_for"]


@dataclass(frozen=True)
class Twin:
    """A numba twin of one Python callable and how to pack its parameters."""

    python: Callable
    compiled: Callable
    pack: Callable                     # params -> tuple of arrays, the twin's last argument


@dataclass(frozen=True)
class FlowTwin:
    """A fused flow map for the models ``match`` accepts; ``pack(model)`` gives its parameter tuple."""

    name: str
    match: Callable
    rhs: Callable
    signals: Callable
    pack: Callable


_TWINS: dict = {}
_FLOWS: list = []


def register_twin(python: Callable, compiled: Callable, pack: Callable) -> Twin:
    """Pair ``python`` with its numba twin ``compiled``; registering the same function again replaces it."""
    tw = Twin(python, compiled, pack)
    _TWINS[python] = tw
    return tw


def twin_of(fn) -> Twin | None:
    """The registered twin of ``fn``, or ``None``."""
    try:
        return _TWINS.get(fn)
    except TypeError:                  # an unhashable callable has no twin
        return None


def register_flow(name: str, match: Callable, rhs: Callable, signals: Callable, pack: Callable) -> FlowTwin:
    """Register a fused flow map for the models ``match(model)`` accepts (a name registered again is replaced).

    ``rhs`` and ``signals`` must be numba functions importable as ``module.name`` (so that the kernel that
    calls them can be cached on disk). Their last argument, ``cin``, ends with
    :data:`nqcs.kernels.fast.FLOW_MEMO` entries of their own, NaN at the start of a run: room to remember
    values computed from arguments they see again (:func:`nqcs.kernels.fast.memo_sin`; the arms keep the
    sines of ``u_f``'s argument and of the held angles there).
    """
    ft = FlowTwin(name, match, rhs, signals, pack)
    _FLOWS[:] = [f for f in _FLOWS if f.name != name] + [ft]
    return ft


def flow_for(model) -> FlowTwin | None:
    """The first registered fused kernel whose ``match`` accepts ``model``, or ``None``."""
    for f in _FLOWS:
        if f.match(model):
            return f
    return None
