"""A system's ``params`` dict as compiled code sees it: a named tuple indexed by literal strings.

A user function reads its parameters as ``p["g"]``. The reference engine passes the dict; the
compiled engine passes a named tuple of the same entries, and the ``getitem`` overload below
resolves ``p["g"]`` with a constant key at compile time to a field (no hashing, no lookup:
numba's typed dict costs a string hash per access, which dominated user models). Values may
mix scalars and arrays of any shape. A function that indexes ``p`` with a computed key cannot
use the tuple; :func:`nqcs.compile.pack._twin` then passes a typed dict, as before.
"""
from __future__ import annotations

import operator
import sys
from collections import namedtuple

import numpy as np
from numba import types
from numba.extending import overload

__all__ = ["params_tuple", "PREFIX"]

PREFIX = "NqcsParams_"


def _params_class(names):
    """The named tuple class for these keys, named so that a later process rebuilds it from its name alone."""
    tname = PREFIX + ",".join(names).encode().hex()
    mod = sys.modules[__name__]
    nt = mod.__dict__.get(tname)
    if nt is None:
        nt = namedtuple(tname, [f"f{k}" for k in range(len(names))] or ["nofields"])
        nt.__module__ = __name__
        nt._keys = tuple(names)
        setattr(mod, tname, nt)
    return nt


def __getattr__(name):
    # numba's cache index names these classes (pickled by reference): rebuilt from the name in a new process
    if name.startswith(PREFIX):
        try:
            keys = bytes.fromhex(name[len(PREFIX):]).decode()
        except ValueError:
            raise AttributeError(name) from None
        return _params_class([k for k in keys.split(",") if k] if keys else [])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def params_tuple(params: dict):
    """The named tuple for ``params`` (numbers as floats, arrays as float arrays), or ``None`` if a value cannot go."""
    keys = [str(k) for k in params]
    if any("," in k for k in keys):
        return None
    vals = []
    for v in params.values():
        if isinstance(v, (bool, np.bool_)):
            vals.append(bool(v))
        elif isinstance(v, (int, float, np.integer, np.floating)):
            vals.append(float(v))
        elif isinstance(v, str):
            vals.append(v)
        else:
            a = np.asarray(v)
            if a.dtype.kind not in "biuf":
                return None
            # a 0-d array is its number (as the reference engine's arithmetic treats it)
            vals.append(float(a) if a.ndim == 0 else np.ascontiguousarray(a, dtype=np.float64))
    cls = _params_class(keys)
    return cls(*vals) if keys else cls(0)


@overload(operator.getitem, prefer_literal=True)
def _getitem(p, key):
    if (isinstance(p, types.BaseNamedTuple) and p.instance_class.__name__.startswith(PREFIX)
            and isinstance(key, types.StringLiteral)):
        keys = getattr(p.instance_class, "_keys", None)
        if keys is not None and key.literal_value in keys:
            idx = keys.index(key.literal_value)
            return lambda p, key: p[idx]
    return None
