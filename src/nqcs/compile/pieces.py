"""User pieces of the hybrid loop (W, phi, triggers, protocols, quantizers) prepared for compiled code.

A piece is the Python function the reference engine calls, compiled as it is by numba:

* a plain function (``W(e, mu, m, kappa, b, layout)``, ``phi(z, layout)``), or a numba
  dispatcher, is called as it is;
* a component object (a :class:`~nqcs.Trigger`, :class:`~nqcs.Protocol` or
  :class:`~nqcs.quantizers.Quantizer` subclass, or a callable object used as W or phi) is called
  through its class's method (``evaluate``, ``select``, ``quantize``, ``__call__``) with ``self``
  replaced by a named tuple of its fields (dataclass fields, or its ``__dict__``): the method
  may read ``self.threshold`` and the like, numbers, strings and numeric arrays.

``layout`` is a :class:`~nqcs.compile.layout.PackedLayout`. A protocol's state (what its
``init_state`` returns) lives in the kernel as one row of a float array: ``None``, an ``int``,
a ``float`` or a 1-d float array of fixed length.
"""
from __future__ import annotations

import dataclasses
import sys
import types
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

__all__ = ["Piece", "piece", "self_tuple"]

_ROLES = {"w": "__call__", "phi": "__call__", "gamma": "evaluate", "select": "select", "quant": "quantize"}


@dataclass(eq=False)
class Piece:
    """One user piece: which hook calls it, for which network (or node), and with what."""

    role: str                  # "w", "phi", "gamma", "select", "quant"
    index: int                 # the network (global node index for "quant")
    where: str                 # "network 'bus': trigger MyTrigger", for messages
    fn: object                 # the function numba compiles (plain, a dispatcher, or the class's method)
    self_value: object         # the named tuple standing for self, or None for a plain function
    layout: object = None      # the PackedLayout (W, phi, triggers)
    state: str = "none"        # protocols: "none", "int", "float", "array"
    n_state: int = 0
    state0: object = None


def _is_function(obj) -> bool:
    from numba.core.registry import CPUDispatcher

    return isinstance(obj, (types.FunctionType, CPUDispatcher))


def _field_value(where, name, v):
    from .pack import NotCompilable

    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        if not -2 ** 63 <= int(v) < 2 ** 63:
            raise NotCompilable(f"{where}: field {name} = {v!r} does not fit a 64-bit integer (compiled code "
                                "holds int64)")
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, np.ndarray)):
        try:
            a = np.asarray(v)
        except (ValueError, OverflowError):      # ragged nesting, or integers beyond int64
            a = None
        if a is not None and a.dtype.kind in "biuf" and a.ndim >= 1:
            # a copy: compiled code never writes into the user's object (a piece that writes into its own
            # array fields sees, in every compiled run, the fields as they were when the model was prepared)
            return np.array(a, dtype=np.int64 if a.dtype.kind in "iu" else
                            (np.bool_ if a.dtype.kind == "b" else np.float64), order="C", copy=True)
    raise NotCompilable(f"{where}: field {name} = {v!r} cannot be passed to compiled code (numbers, strings and "
                        "numeric arrays can)")


def _self_class(cls_name, names):
    """The named tuple class for these fields, named so that it can be rebuilt from its name alone."""
    tname = f"Self_{cls_name}_{','.join(names).encode().hex()}"
    mod = sys.modules[__name__]
    nt = mod.__dict__.get(tname)
    if nt is None:
        nt = namedtuple(tname, names if names else ["nofields"])
        nt.__module__ = __name__
        setattr(mod, tname, nt)
    return nt


def __getattr__(name):
    # numba's cache index names these classes (pickled by reference): a later process rebuilds any of them
    # from its name, before the piece that made it has been packed (or after its class changed)
    if name.startswith("Self_"):
        cls_name, _, hexed = name[len("Self_"):].rpartition("_")
        try:
            fields = bytes.fromhex(hexed).decode()
        except ValueError:
            raise AttributeError(name) from None
        return _self_class(cls_name, [f for f in fields.split(",") if f])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def self_tuple(obj, where):
    """A named tuple of ``obj``'s fields, importable by name (so that numba can cache code typed on it)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        names = [f.name for f in dataclasses.fields(obj)]
    else:
        names = sorted(k for k in vars(obj) if not k.startswith("__"))
    values = [_field_value(where, n, getattr(obj, n)) for n in names]
    nt = _self_class(type(obj).__name__, names)
    return nt(*values) if names else nt(0)


def piece(role, index, where, obj, layout=None, n_nodes=0) -> Piece:
    """The :class:`Piece` for ``obj`` in ``role`` (raises ``NotCompilable`` naming what cannot be passed)."""
    from .pack import NotCompilable

    if _is_function(obj) and role in ("w", "phi"):
        return Piece(role, index, where, obj, None, layout)
    method = _ROLES[role]
    fn = getattr(type(obj), method, None)
    if not isinstance(fn, types.FunctionType):
        raise NotCompilable(f"{where}: {type(obj).__name__}.{method} is not a plain Python method")
    p = Piece(role, index, where, fn, self_tuple(obj, where), layout)
    if role == "select":
        s0 = obj.init_state(n_nodes)
        if s0 is None:
            p.state = "none"
        elif isinstance(s0, (bool, np.bool_)):
            raise NotCompilable(f"{where}: init_state returned a bool; the compiled engine keeps None, an int, a float "
                                "or a 1-d float array")
        elif isinstance(s0, (int, np.integer)):
            p.state, p.n_state, p.state0 = "int", 1, np.array([float(s0)])
        elif isinstance(s0, (float, np.floating)):
            p.state, p.n_state, p.state0 = "float", 1, np.array([float(s0)])
        else:
            a = np.asarray(s0)
            if a.ndim != 1 or a.dtype.kind not in "fiu":
                raise NotCompilable(f"{where}: init_state returned {s0!r}; the compiled engine keeps None, an int, a "
                                    "float or a 1-d float array")
            p.state, p.n_state, p.state0 = "array", a.size, a.astype(float)
    return p


def first_line(err) -> str:
    """The first meaningful line of a numba error (its messages run to pages)."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    for ln in lines:
        if not ln.startswith(("Failed in", "During:", "File ", "^", "- Resolution failure", "[1]")):
            return ln[:300]
    return (lines[0] if lines else type(err).__name__)[:300]

