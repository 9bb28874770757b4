"""The robot arms' compiled twins and their fused kernel, registered in :mod:`nqcs.compile.registry`.

Importing :mod:`nqcs.examples.robot_arms` registers them: the arms' Python pieces get numba twins
(used by the generic kernel when the arms are mixed with other pieces), and a model made of
exactly the arms (plant, reference, controller, feedforward with equal parameters) runs the fused,
allocation-free flow map of :mod:`._twins` in a kernel that :mod:`nqcs.kernels.generated` builds and
caches. The kernels never import this module.
"""
from __future__ import annotations

import numpy as np
from ...compile.registry import register_flow, register_twin
from . import _twins


def pack(params):
    """The twins' parameter tuple ``(a, b, c, (uf_amplitude, uf_frequency))``."""
    return (np.ascontiguousarray(params["a"], float), np.ascontiguousarray(params["b"], float),
            np.ascontiguousarray(params["c"], float),
            np.array([float(params["uf_amplitude"]), float(params["uf_frequency"])]))


def register(py):
    """Register the twins of ``py``'s arm functions (the module :mod:`nqcs.examples.robot_arms`)."""
    for fn, tw in ((py.arms_dynamics, _twins.arms_dynamics), (py.arms_output, _twins.arms_output),
                   (py.controller_output, _twins.arms_controller), (py.feedforward_output, _twins.arms_feedforward)):
        register_twin(fn, tw, pack)

    def is_arms(model, networked_uc: bool):
        sysm = model.system
        p, r, c, ff = sysm.plant, sysm.reference, sysm.controller, sysm.feedforward
        ok = (model.n_p == 4 and model.n_r == 4 and model.n_c == 0          # the fused flow's 8 states
              and p.dynamics is py.arms_dynamics and p.output is py.arms_output and r.dynamics is py.arms_dynamics
              and r.output is py.arms_output and c.output is py.controller_output and c.n_states == 0
              and ff.output is py.feedforward_output
              and all(s_.params is p.params or all(np.array_equal(np.asarray(s_.params[k]), np.asarray(p.params[k]))
                                                    for k in ("a", "b", "c")) for s_ in (r, c, ff)))
        return ok and (bool(model.mask[10] and model.mask[11]) == networked_uc)

    register_flow("robot-arms", lambda m: is_arms(m, True), _twins.arms_rhs, _twins.arms_signals,
                  lambda m: pack(m.system.feedforward.params))
    register_flow("robot-arms-live-uc", lambda m: is_arms(m, False), _twins.arms_rhs_live, _twins.arms_signals,
                  lambda m: pack(m.system.feedforward.params))
