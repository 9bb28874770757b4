"""One kernel for every closed loop of user functions: the flow called through a function pointer.

A kernel that calls a model's functions directly is specialised on them: numba compiles the whole
hybrid loop again for every new model (about 20 s, LLVM on the one large loop). Here the loop is
compiled once per machine for every model whose pieces are nqcs's own (protocols, triggers, W,
phi, quantizers) and whose flow is made of user functions: it receives the flow as two functions
of one fixed signature,

    rhs(t, x, zhat, mask, B, dx, z, cin)       sig(t, x, zhat, mask, B, z, cin)

(numba's first-class function type; a call costs one indirect jump), generated per model in
:mod:`nqcs.kernels.generated` and compiled in a few seconds, with the model's parameters in one
float vector ``B`` (values change between runs without a compile; their layout is part of the
generated text). A model with user pieces, or parameters that are not floats, float arrays, bools
or strings (a typed dict), keeps a kernel of its own.
"""
from __future__ import annotations

import numba
from numba import types

__all__ = ["IndirectKernel", "RHS_SIG", "SIG_SIG"]

_F1 = types.float64[::1]
_B1 = types.boolean[::1]
#: The signatures of the two functions (``void``: they write into ``dx`` and ``z``).
RHS_SIG = types.void(types.float64, _F1, _F1, _B1, _F1, _F1, _F1, _F1)
SIG_SIG = types.void(types.float64, _F1, _F1, _B1, _F1, _F1, _F1)
_RHS_T, _SIG_T = types.FunctionType(RHS_SIG), types.FunctionType(SIG_SIG)


class IndirectKernel:
    """``kernel(P, HP, S, *args)`` as the driver calls it: the shared kernel with this model's two functions.

    The functions and the kernel are compiled (or loaded from numba's cache) at the first call, so that
    ``kernel_compiled_now`` and ``compile_s`` of a result count them.
    """

    def __init__(self, rhs, sig):
        self.rhs, self.sig = rhs, sig
        self._entry = None

    def _dispatchers(self):
        from .generated import indirect_module

        return self.rhs, self.sig, indirect_module().kernel

    def compile_count(self) -> int:
        """Compilations (not loads from numba's disk cache) of the three dispatchers in this process."""
        n = 0
        for d in self._dispatchers():
            st = d.stats
            n += sum(st.cache_misses.values()) if st.cache_path else len(d.overloads)
        return n

    def __call__(self, P, HP, S, *args):
        if self._entry is None:
            rhs, sig, kern = self._dispatchers()
            for f, s in ((rhs, RHS_SIG), (sig, SIG_SIG)):
                if s.args not in f.overloads:
                    f.compile(s.args)
            argt = (_RHS_T, _SIG_T) + tuple(numba.typeof(a) for a in (P, HP, S) + args)
            if argt not in kern.overloads:
                kern.compile(argt)
            self._entry = kern.overloads[argt].entry_point
        return self._entry(self.rhs, self.sig, P, HP, S, *args)
