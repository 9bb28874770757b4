"""One kernel for every closed loop of user functions: the flow called through a function pointer.

A kernel that calls a model's functions directly is specialised on them: numba compiles the whole
hybrid loop again for every new model (about 20 s, LLVM on the one large loop). Here the loop is
compiled once per machine for every model whose pieces (protocols, triggers, W, phi,
quantizers) are nqcs's own or written by the user, and whose flow is made of user functions: it receives the
flow as two functions of one fixed signature,

    rhs(t, x, zhat, mask, B, dx, z, cin)       sig(t, x, zhat, mask, B, z, cin)

(numba's first-class function type; a call costs one indirect jump), generated per model in
:mod:`nqcs.kernels.generated` and compiled in a few seconds, with the model's parameters in one
float vector ``B`` (values change between runs without a compile; their layout is part of the
generated text). The five hooks of user pieces (W, phi, triggers, protocols, quantizers) come the
same way, with each piece's fields and layout in one float and one integer vector (``HP``); a model
without a piece of some kind gets a no-op hook. A model whose parameters one float vector cannot
hold (a typed dict for computed keys, integer arrays), or whose flow is nqcs's own (the linear family,
a registered fused flow map such as the robot arms: inlined, faster), keeps a kernel of its own.
"""
from __future__ import annotations

import numba
import numpy as np
from numba import types

__all__ = ["IndirectKernel", "SIGNATURES"]

_F1 = types.float64[::1]
_I1 = types.int64[::1]
_B1 = types.boolean[::1]
_S2 = types.float64[:, ::1]
_H = types.Tuple((_F1, _I1))
_i, _f = types.int64, types.float64
#: The signatures of the seven functions, in the kernel's order: the flow (``void``: they write into
#: ``dx`` and ``z``) and the five hooks of user pieces (``HP = (HB, HI)``: their fields and layouts).
SIGNATURES = (
    types.void(_f, _F1, _F1, _B1, _F1, _F1, _F1, _F1),     # rhs(t, x, zhat, mask, B, dx, z, cin)
    types.void(_f, _F1, _F1, _B1, _F1, _F1, _F1),          # sig(t, x, zhat, mask, B, z, cin)
    _f(_i, _F1, _F1, _F1, _i, _H),                         # hw(i, e, mu, m, kappa, HP)
    _f(_i, _F1, _H),                                       # hphi(i, z, HP)
    _f(_i, _F1, _F1, _F1, _F1, _i, _H),                    # hgam(i, z, e, mu, m, kappa, HP)
    _i(_i, _S2, _i, _F1, _H),                              # hsel(i, S, kappa, errs, HP)
    _F1(_i, _F1, _H),                                      # hq(nd, v, HP)
)
RHS_SIG, SIG_SIG = SIGNATURES[0], SIGNATURES[1]
_TYPES = tuple(types.FunctionType(s_) for s_ in SIGNATURES)


class IndirectKernel:
    """``kernel(P, HP, S, *args)`` as the driver calls it: the shared kernel with this model's seven functions.

    The functions and the kernel are compiled (or loaded from numba's cache) at the first call, so that
    ``kernel_compiled_now`` and ``compile_s`` of a result count them.
    """

    def __init__(self, fns, entry="kernel"):
        self.fns = tuple(fns)
        self.rhs, self.sig = self.fns[0], self.fns[1]
        self.entry = entry           # the shared module's "kernel" (RK4), "kernel_rk45", or their "_lean" twins
        self._kern = None
        self._entries = {}           # the argument types' fingerprint -> the compiled entry point

    @classmethod
    def of(cls, mod, entry="kernel"):
        """The one object for a generated module and an entry of the shared kernel (its entry points found
        once per process)."""
        memo = mod.__dict__.setdefault("_nqcs_indirect", {})
        got = memo.get(entry)
        if got is None:
            got = memo[entry] = cls((mod.rhs, mod.sig, mod.hw, mod.hphi, mod.hgam, mod.hsel, mod.hq), entry)
        return got

    def _dispatchers(self):
        if self._kern is None:
            from .generated import indirect_module

            self._kern = getattr(indirect_module(), self.entry)
        return self.fns + (self._kern,)

    def compile_count(self) -> int:
        """Compilations (not loads from numba's disk cache) of the eight dispatchers in this process."""
        n = 0
        for d in self._dispatchers():
            st = d.stats
            n += sum(st.cache_misses.values()) if st.cache_path else len(d.overloads)
        return n

    def __call__(self, P, HP, S, *args):
        key = _fingerprint((P, HP, S) + args)
        entry = self._entries.get(key)
        if entry is None:
            _memo_addresses(self.fns)
            *fns, kern = self._dispatchers()
            for f, s_ in zip(fns, SIGNATURES):
                if s_.args not in f.overloads:
                    f.compile(s_.args)
            argt = _TYPES + tuple(numba.typeof(a) for a in (P, HP, S) + args)
            if argt not in kern.overloads:
                _await_helper(self.entry, argt)          # compiled by the helper process: loaded from disk
                announce(self.entry, argt, kern)
                kern.compile(argt)
            entry = self._entries[key] = kern.overloads[argt].entry_point
        return entry(*self.fns, P, HP, S, *args)


def _fingerprint(v):
    """What numba's type of ``v`` depends on, cheaper to compute than ``numba.typeof`` (arrays: dtype,
    dimensions, layout, writeability; tuples: their items; other values: their class)."""
    if isinstance(v, tuple):
        return (type(v),) + tuple(_fingerprint(x) for x in v)
    if isinstance(v, np.ndarray):
        f = v.flags
        return (v.dtype, v.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    return type(v)


_OURS: set = set()          # the generated dispatchers whose addresses are remembered (their ids; kept alive)
_KEEP: list = []


def _memo_addresses(fns):
    """Remember the addresses numba looks up when it receives one of ``fns`` as a first-class function.

    At every call of the kernel numba asks Python for the two addresses of each of the seven functions
    (``numba.experimental.function_type._get_wrapper_address`` / ``_get_jit_address``: a compile-result
    lookup and an LLVM symbol search each, about 0.19 ms a call in all, as much as a short run). An
    overload, once compiled, never changes, so for nqcs's own generated dispatchers the answer is
    remembered; every other object goes to numba's functions as before.
    """
    try:
        from numba.experimental import function_type as ft
    except ImportError:  # pragma: no cover - another numba: its lookups as they are
        return
    if not (callable(getattr(ft, "_get_wrapper_address", None)) and callable(getattr(ft, "_get_jit_address", None))):
        return  # pragma: no cover - another numba

    for f in fns:
        if id(f) not in _OURS:
            _OURS.add(id(f))
            _KEEP.append(f)
    if getattr(ft._get_wrapper_address, "_nqcs", False):
        return
    memo = {}

    def remembered(orig, tag):
        def get(func, sig):
            if id(func) not in _OURS:
                return orig(func, sig)
            key = (tag, id(func), sig)
            addr = memo.get(key)
            if addr is None:
                addr = memo[key] = orig(func, sig)
            return addr

        get._nqcs = True
        get.__doc__ = orig.__doc__
        return get

    ft._get_wrapper_address = remembered(ft._get_wrapper_address, "w")
    ft._get_jit_address = remembered(ft._get_jit_address, "j")


# -- compiling the shared kernel in a helper process ---------------------------------------------------------
_HELPERS: dict = {}         # (entry, argument types) -> the helper process compiling it (or None: done / failed)

_HELPER_CODE = """
import pickle, sys
entry, argt = pickle.loads(sys.stdin.buffer.read())
from nqcs.kernels.generated import indirect_module
getattr(indirect_module(), entry).compile(argt)
"""


_ENTRIES = {"kernel": "RK4, with user pieces", "kernel_rk45": "RK45, with user pieces",
            "kernel_lean": "RK4", "kernel_rk45_lean": "RK45"}
_ANNOUNCED: set = set()     # (entry, argument types) announced in this process


def announce(entry, argt, kern=None) -> bool:
    """Say once per process (a :class:`~nqcs.CompileNotice`) that the shared kernel's ``entry`` is compiled for
    ``argt`` now: when it is neither in this process nor on disk. Returns whether it is compiled now."""
    if (entry, argt) in _ANNOUNCED:
        return False
    if kern is None:
        from .generated import indirect_module

        kern = getattr(indirect_module(), entry)
    if argt in kern.overloads or _on_disk(kern, argt):
        return False
    import warnings

    from ..errors import CompileNotice
    from .generated import cache_dir, user_stacklevel

    _ANNOUNCED.add((entry, argt))
    warnings.warn(CompileNotice(f"nqcs: compiling nqcs's kernel for models of user functions ({_ENTRIES.get(entry, entry)}"
                                f"), once on this machine (about 10 s; later processes load it from "
                                f"{cache_dir()})"), stacklevel=user_stacklevel())
    return True


def prewarm(argt, entry="kernel"):
    """Start compiling the shared kernel for the argument types ``argt`` in a helper process, when it is in
    neither this process nor the disk cache.

    The first model of user functions on a machine waits for two compiles: its own functions (about 2 s)
    and the shared kernel (about 8 s), one after the other, since numba compiles one function at a time in
    a process. The helper compiles the kernel into the disk cache on another core while this process
    compiles the model's functions; the first call then loads it (:meth:`IndirectKernel.__call__` waits
    for the helper). Off with ``NQCS_COMPILE_HELPER=0``; a helper that cannot start, fails or is
    interrupted leaves the compile to this process, as before.
    """
    import os
    import pickle
    import subprocess
    import sys

    key = (entry, argt)
    if key in _HELPERS:
        return
    _HELPERS[key] = None
    try:
        from .generated import indirect_module

        kern = getattr(indirect_module(), entry)
        if not announce(entry, argt, kern):
            return                                   # compiled here, or on disk: nothing to wait for
        if os.environ.get("NQCS_COMPILE_HELPER", "1") == "0" or (os.cpu_count() or 1) < 2:
            return                                   # this process compiles it, at the first call
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([p for p in sys.path if p] +
                                                          [os.environ.get("PYTHONPATH", "")]))
        proc = subprocess.Popen([sys.executable, "-c", _HELPER_CODE], stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        proc.stdin.write(pickle.dumps((entry, argt)))
        proc.stdin.close()
    except Exception:  # noqa: BLE001 - no helper: this process compiles, as without one
        return
    _HELPERS[key] = proc


def _on_disk(kern, argt) -> bool:
    """Whether numba's disk cache holds ``kern`` for ``argt`` (its index read, the code not loaded)."""
    try:
        cache = kern._cache
        return cache._index_key(argt, kern.targetctx.codegen()) in cache._cache_file._load_index()
    except Exception:  # noqa: BLE001 - another numba: load it to know (it is loaded again at the call)
        return kern._cache.load_overload(argt, kern.targetctx) is not None


def _await_helper(entry, argt, timeout=600.0):
    """Wait for the helper compiling ``(entry, argt)``, if one runs; Ctrl-C stops it."""
    proc = _HELPERS.get((entry, argt))
    if proc is None:
        return
    _HELPERS[(entry, argt)] = None
    import subprocess

    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()                                  # this process compiles instead
    except BaseException:                            # Ctrl-C: the helper goes too
        proc.kill()
        raise
