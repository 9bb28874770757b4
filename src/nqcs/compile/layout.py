"""A network's layout as the compiled engine hands it to user functions, and helpers for both engines.

A user ``W(e, mu, m, kappa, b, layout)``, ``phi(z, layout)``, trigger or protocol receives
``layout``: in the reference engine the :class:`~nqcs.networks.NetworkLayout`, in the compiled
engine a :class:`PackedLayout`, a named tuple of integer arrays with the same names. Code that
reads only these fields (and the helpers below, which numba compiles as well) gives the same
answer in both engines:

=================  ===========================================================================
field              meaning (indices into the network's local vectors ``z``, ``e``, ``m``)
=================  ===========================================================================
``global_index``   position of each local entry in the full signal vector ``(y_p, y_r, u_f, u_c)``
``node_lo/hi``     node ``l`` holds the entries ``node_lo[l]:node_hi[l]``
``yp, yr, uf, uc`` the entries of each channel
``eta_p, eta_r``   per output component with an end here: its ``y_p`` / ``y_r`` entry, or ``-1``
``pair_p, pair_r`` the output components with both ends here
=================  ===========================================================================

Examples
--------
>>> import numpy as np, nqcs
>>> def W(e, mu, m, kappa, b, layout):      # the example's omega |e_a| + |mu| (Section V), omega = 0.1
...     ea = np.concatenate((nqcs.e_eta(e, layout), e[layout.uc]))
...     return 0.1 * np.sqrt(np.sum(ea * ea)) + np.sqrt(np.sum(mu * mu))
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba.extending import register_jitable

__all__ = ["PackedLayout", "pack_layout", "e_eta", "eta"]

FIELDS = ("global_index", "node_lo", "node_hi", "yp", "yr", "uf", "uc", "eta_p", "eta_r", "pair_p", "pair_r")

#: The layout of one network as compiled code sees it (every field a 1-d int64 array).
PackedLayout = namedtuple("PackedLayout", FIELDS)


def pack_layout(layout) -> PackedLayout:
    """The :class:`PackedLayout` of a :class:`~nqcs.networks.NetworkLayout`."""
    return PackedLayout(*(np.ascontiguousarray(getattr(layout, f), dtype=np.int64) for f in FIELDS))


@register_jitable
def e_eta(e, layout):
    """``e_eta = e_p - e_r`` per output component with an end on the network (the absent end counts 0)."""
    p, r = layout.eta_p, layout.eta_r
    out = np.empty(p.size)
    for k in range(p.size):
        # as NetworkLayout.e_eta computes it: e_p - e_r, each 0.0 where absent (a -0.0 end stays -0.0); about
        # a quarter faster than accumulating into np.zeros, called at every sampling instant of a user W
        out[k] = (e[p[k]] if p[k] >= 0 else 0.0) - (e[r[k]] if r[k] >= 0 else 0.0)
    return out


@register_jitable
def eta(z, layout):
    """The local tracking error ``y_p[k] - y_r[k]`` of the components with both ends on the network."""
    n = layout.pair_p.size
    out = np.empty(n)
    for k in range(n):
        out[k] = z[layout.pair_p[k]] - z[layout.pair_r[k]]
    return out
