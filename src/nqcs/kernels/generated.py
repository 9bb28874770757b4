"""Kernels for a model's own functions, generated once per machine and cached on disk.

numba caches a kernel only when the functions it calls are compile-time constants reached as
*module attributes*; a kernel that receives them as (dispatcher) arguments is compiled again in
every process (28-30 s for an inverted pendulum with Python dynamics). So nqcs writes a small module
per combination of functions into a cache folder it owns::

    $NQCS_CACHE_DIR/kernels/nqcs_kernel_<hash>.py      (default ~/.cache/nqcs)

in which each function is an attribute (``f0 = njit(cache=True)(_m0.pendulum_dynamics)``) and
the kernel calls them through the module (``_self.f0``). One generator, :func:`build_kernel`,
covers every family: the closed loop's flow (the linear family, a registered fused flow map, or
the model's seven callables) and the five hooks for user pieces (W, phi, triggers, protocols,
quantizers; :mod:`nqcs.compile.pieces`), each a function that dispatches on the network (or
node) index to the user's compiled function. The hash covers the source files of every module
involved (the user's, nqcs's kernels, numba's and Python's versions), so an edit to any of them
gives a new module and a fresh compile; numba's own cache then makes every later process load
the kernel instead of compiling it.

A model of user functions with nqcs's own pieces gets only its two flow functions here
(``("indirect", ...)``): they run in the one kernel of :func:`indirect_module`, shared by all such
models and called through a function pointer (:mod:`nqcs.kernels.indirect`).

Only functions importable as ``module.name`` (or ``module.Class.method``) from another process
can be cached; for a model with a closure, a lambda or a function defined in ``__main__`` the
same module is built in memory and compiled in this process only (the note says why).
"""
from __future__ import annotations

import enum
import hashlib
import importlib
import importlib.util
import inspect
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["cache_dir", "build_kernel", "indirect_module"]

_LOADED: dict = {}


def cache_dir() -> Path:
    """The folder nqcs owns for generated kernels (``$NQCS_CACHE_DIR/kernels``, default ``~/.cache/nqcs``)."""
    root = os.environ.get("NQCS_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "nqcs")
    return Path(root) / "kernels"


def _ref(obj):
    """``(module_name, dotted attribute path)`` under which ``obj`` is importable from another process, else a reason."""
    py = getattr(obj, "py_func", obj)
    mod, name = getattr(py, "__module__", None), getattr(py, "__qualname__", None)
    if not mod or not name:
        return None, f"{obj!r} has no module and name"
    if mod == "__main__" or "<" in name:
        return None, f"{mod}.{name} is not importable from another process (defined in __main__, locally or as a lambda)"
    try:
        target = importlib.import_module(mod)
    except Exception:  # noqa: BLE001
        return None, f"module {mod!r} of {name} cannot be imported"
    for part in name.split("."):
        target = getattr(target, part, None)
    if target is not obj:
        return None, f"{mod}.{name} is not the object given"
    return (mod, name), None


_HASHES: dict = {}      # (modules, their files' sizes and modification times) -> the hash of their contents
_OWN: list = []         # the hash of nqcs's own kernel sources, read once per process
_FILES: dict = {}       # module name -> its source file


def _source_hash(modules) -> str:
    """The hash of what a cached kernel's compiled code depends on besides its own text.

    nqcs's kernel sources are hashed once per process: the kernel imports the modules this process
    has loaded, so a file edited on disk after they were imported is not what it runs. A user
    module's file is checked by size and modification time on every build, so that a module
    reloaded after an edit (``importlib.reload``, IPython's autoreload) gets a new kernel.
    """
    if not _OWN:
        import numba

        from .. import __version__

        here = Path(__file__).parent
        h = hashlib.sha256(f"nqcs {__version__} numba {numba.__version__} python {sys.version}".encode())
        # every module of the kernels (a piece moved to a new module still changes the key) and the compile
        # modules the generated text reads
        # (errors.py: the kernel's status codes are constants of its code)
        for f in sorted(p.name for p in here.glob("*.py")) + ["../compile/layout.py", "../compile/pieces.py",
                                                               "../compile/inplace.py", "../errors.py"]:
            h.update(f.encode())
            h.update((here / f).read_bytes())
        _OWN.append(h.hexdigest())
    mods = sorted(set(modules))
    if not mods:
        return _OWN[0][:24]
    srcs = []
    for mod in mods:
        if mod not in _FILES:
            _FILES[mod] = inspect.getsourcefile(importlib.import_module(mod))
        srcs.append(_FILES[mod])
    stamp = []
    for src in srcs:
        try:
            st = os.stat(src) if src else None
            stamp.append((src, st.st_size, st.st_mtime_ns) if st else (src, -1, -1))
        except OSError:
            stamp.append((src, -1, -1))
    key = (tuple(mods), tuple(stamp))
    if key in _HASHES:
        return _HASHES[key]
    h = hashlib.sha256(_OWN[0].encode())
    for mod, src in zip(mods, srcs):
        h.update(mod.encode())
        h.update(Path(src).read_bytes() if src else b"")
    _HASHES[key] = out = h.hexdigest()[:24]
    return out


def user_stacklevel() -> int:
    """The ``stacklevel`` of a warning that points at the first caller outside nqcs (the user's line)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))       # the nqcs package
    f, level = sys._getframe(1), 1
    while f is not None and os.path.abspath(f.f_code.co_filename).startswith(here + os.sep):
        f, level = f.f_back, level + 1
    return level


def _code_digest(objs) -> str:
    """The hash of the code a kernel compiles from the user's objects, as this process holds it.

    numba compiles the functions in memory and freezes the module globals they read; the source file
    on disk may differ (edited after the import) and a helper module may have changed. So the key of a
    generated module covers the bytecode of every user function it calls, of the functions those call
    (followed through their globals, closure cells and module attributes, ``pkg.sub.K`` included), and
    the values of the plain globals, cells and defaults they read (numbers, strings, tuples, arrays). nqcs's, numba's and numpy's own code is left out (nqcs's
    kernel sources and the versions are hashed separately).
    """
    import types as _t

    h = hashlib.sha256()
    seen = set()

    def names(code):
        out = list(code.co_names)
        for c in code.co_consts:
            if isinstance(c, _t.CodeType):
                out += names(c)
        return out

    def code_bytes(code):
        # not marshal.dumps: its output depends on reference counts (shared-object flags), so it differs
        # between processes for the same code
        h.update(code.co_code)
        # of co_flags only *args and **kwargs (which numba keeps): its dispatcher, called under a profiler
        # (cProfile), clears CO_OPTIMIZED and the __future__ flags of the user's own code object, which gave the
        # same function a new key, and a compile, mid-process; the rest shows in the counts, names and bytecode
        h.update(repr((code.co_name, code.co_names, code.co_varnames, code.co_freevars, code.co_cellvars,
                       code.co_argcount, code.co_posonlyargcount, code.co_kwonlyargcount,
                       code.co_flags & (inspect.CO_VARARGS | inspect.CO_VARKEYWORDS))).encode())
        for c in code.co_consts:
            if isinstance(c, _t.CodeType):
                code_bytes(c)
            elif isinstance(c, frozenset):                 # `x in {"a", "b"}`: its order follows the str hash seed
                h.update(repr(sorted(repr(v) for v in c)).encode())
            else:
                h.update(repr(c).encode())

    def value(tag, v, depth=0):
        if isinstance(v, enum.Enum):                       # numba freezes a member's value (a plain Enum's too)
            h.update(f"{tag} enum {type(v).__module__}.{type(v).__qualname__}.{v.name}".encode())
            value(f"{tag}.value", v.value, depth)
        elif isinstance(v, (bool, int, float, complex, str, bytes, type(None))):
            h.update(repr((tag, type(v).__name__, v)).encode())
        elif isinstance(v, np.generic):                    # a numpy scalar (np.float32(2.0), np.int64, np.bool_)
            h.update(f"{tag} {v.dtype}".encode())
            h.update(v.tobytes())
        elif isinstance(v, np.dtype):
            h.update(f"{tag} dtype {v.str}".encode())
        elif isinstance(v, np.ndarray):
            h.update(f"{tag} {v.dtype} {v.shape}".encode())
            h.update(np.ascontiguousarray(v).tobytes())
        elif isinstance(v, tuple):
            # item by item: repr() shortens an array of over 1,000 entries to "...", hiding an edit inside it;
            # a named tuple's class and field names too (numba reads op.a by the field's name)
            h.update(f"{tag} tuple {len(v)} {type(v).__module__}.{type(v).__qualname__} "
                     f"{getattr(type(v), '_fields', None)}".encode())
            for k, item in enumerate(v):
                if hasattr(getattr(item, "py_func", item), "__code__"):
                    walk(item, depth + 1)                  # a function in a tuple global: numba calls it
                else:
                    value(f"{tag}[{k}]", item, depth)
        elif isinstance(v, type) and v.__module__.split(".")[0] not in ("nqcs", "numba", "numpy", "builtins"):
            # a class (an IntEnum, a class attribute read as C.K): numba freezes the values it reads
            h.update(f"{tag} class {v.__qualname__}".encode())
            ct = getattr(v, "class_type", None)            # a numba jitclass: its fields' types and its methods
            if ct is not None and hasattr(ct, "jit_methods"):
                h.update(repr(sorted((k, str(t)) for k, t in getattr(ct, "struct", {}).items())).encode())
                for name_, fn in sorted(ct.jit_methods.items()):
                    h.update(name_.encode())
                    walk(fn, depth + 1)
                for name_, acc in sorted(getattr(ct, "jit_props", {}).items()):
                    for kind in sorted(acc):
                        h.update(f"{name_}.{kind}".encode())
                        walk(acc[kind], depth + 1)
                return                                     # (its attributes are numba's, some named by address)
            members = getattr(v, "__members__", None)
            if members is not None:                        # an Enum: its members' values
                for name_, m in members.items():
                    value(f"{tag}.{name_}", getattr(m, "value", m), depth)
            for name_, a in sorted(vars(v).items()):
                if not name_.startswith("__"):
                    value(f"{tag}.{name_}", a, depth)
        elif type(v).__module__.split(".")[0] == "numba":
            from numba.core import types as nbt

            if isinstance(v, nbt.Type):                    # a numba type (float64): by what it says
                h.update(f"{tag} numba type {v}".encode())
                return
            # a @vectorize ufunc or a @cfunc: the Python function behind it (its body edited had kept the key);
            # numba's own objects (objmode, literal_unroll) by their names
            fns = [f for f in (getattr(getattr(v, "_dispatcher", None), "py_func", None), getattr(v, "_pyfunc", None))
                   if f is not None]
            h.update(f"{tag} {type(v).__module__}.{type(v).__qualname__}".encode())
            for f in fns:
                walk(f, depth + 1)
        else:
            # anything else by what it is: a builtin or numpy function, a ufunc, a class of numpy's or Python's
            # (``op = math.sqrt`` in a helper module, edited to ``math.exp``, had kept the key: a stale kernel)
            name = getattr(v, "__qualname__", None) or getattr(v, "__name__", None)
            h.update(f"{tag} {type(v).__module__}.{type(v).__qualname__} {getattr(v, '__module__', None)}.{name}"
                     .encode())

    def walk(obj, depth):
        py = getattr(obj, "py_func", obj)
        py = getattr(py, "__func__", py)                   # staticmethod, classmethod
        code = getattr(py, "__code__", None)
        if code is None:
            return
        if id(py) in seen:                                 # hashed already; where it is reached again counts too
            h.update(f"again {getattr(py, '__module__', '')}.{getattr(py, '__qualname__', '')}".encode())
            return
        if depth > 200:                                    # deeper than this is not followed: a digest that
            h.update(os.urandom(16))                       # never matches again (no stale cache, no reuse)
            return
        seen.add(id(py))
        mod = getattr(py, "__module__", None) or ""
        if mod.split(".")[0] in ("nqcs", "numba", "numpy"):
            h.update(f"lib {mod}.{getattr(py, '__qualname__', '')}".encode())      # which one, not its code
            return
        code_bytes(code)
        value(f"{py.__qualname__}.defaults", py.__defaults__)
        kw = py.__kwdefaults__ or {}
        for name in sorted(kw):
            value(f"{py.__qualname__}.kwdefaults.{name}", kw[name])
        used = names(code)
        # a closure's cells: numba freezes their values when it compiles the function, as it does globals
        for name, cell in zip(code.co_freevars, py.__closure__ or ()):
            try:
                v = cell.cell_contents
            except ValueError:                             # a cell not filled yet
                h.update(f"{name} <empty cell>".encode())
                continue
            one(name, v, used, depth)
        g = getattr(py, "__globals__", {})
        for name in used:
            if name in g:
                one(name, g[name], used, depth)

    def one(tag, v, used, depth, on_path=frozenset()):
        # a value the code reads: a module (its attributes the code names), a function (walked) or a value
        if isinstance(v, _t.ModuleType):
            module(v, used, depth, on_path)
        elif hasattr(getattr(v, "py_func", v), "__code__"):
            walk(v, depth + 1)
        else:
            value(tag, v)

    def module(v, used, depth, on_path):
        # the attributes of a module the code names (``helpers.K``), and those of a module reached through
        # it (``pkg.sub.K``): every name the code uses is looked up in each module on the way
        h.update(f"module {v.__name__}".encode())          # which module (``import cmath as m`` for ``math``)
        if v.__name__.split(".")[0] in ("nqcs", "numba", "numpy", "math", "cmath", "builtins") or id(v) in on_path:
            return
        on_path = on_path | {id(v)}
        d = vars(v)
        for attr in used:
            if attr in d:
                one(f"{v.__name__}.{attr}", d[attr], used, depth, on_path)

    for o in objs:
        walk(o, 0)
    return h.hexdigest()


def _load(text: str, key: str, notice=True):
    """Write the module (atomically) if it is new, import it once per process, return it."""
    if key in _LOADED:
        return _LOADED[key]
    folder = cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    name = f"nqcs_kernel_{key}"
    path = folder / f"{name}.py"
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        import warnings

        from ..errors import CompileNotice

        if notice:
            what = notice if isinstance(notice, str) else "the kernel of this model, once on this machine (about 10-20 s"
            warnings.warn(CompileNotice(f"nqcs: compiling {what}; later processes load it from {folder})"),
                          stacklevel=user_stacklevel())
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=".py")
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        sys.modules.pop(name, None)
        raise
    _LOADED[key] = mod
    return mod


_HEADER = '''"""Generated by nqcs (nqcs.kernels.generated): a kernel for the functions below. Safe to delete."""
import sys

import numpy as np
from numba import njit

from nqcs.kernels import _nbfuncs as _nbf
from nqcs.kernels import fast as _fast
from nqcs.kernels._borrow import borrowed as _b
from nqcs.compile import params as _pr
from nqcs.compile import pieces as _pc
from nqcs.compile import layout as _lay
from nqcs.compile import inplace as _inpl
'''

_NO_HOOKS = {"hw": "_fast.no_w", "hphi": "_fast.no_phi", "hgam": "_fast.no_gamma", "hsel": "_fast.no_select",
             "hq": "_fast.no_quant"}
_NO_RETURN = {"hw": "0.0", "hphi": "0.0", "hgam": "0.0", "hsel": "np.int64(0)", "hq": "v"}
_PP: dict = {}          # per-process modules, by their text and the objects injected into them

_FLOW_USER = '''

@njit(inline="always", cache=_C)
def {sig}(t, x, zhat, mask, P, z, cin):
    _fast.sig_with(_self.g1, _self.g3, _self.g4, _self.g6, t, x, zhat, mask, P, z, cin)


@njit(inline="always", cache=_C)
def {rhs}(t, x, zhat, mask, P, dx, z, cin):
    _fast.rhs_with(_self.g0, _self.g1, _self.g2, _self.g3, _self.g4, _self.g5, _self.g6, t, x, zhat, mask, P, dx,
                   z, cin)
'''

# for the shared kernel (nqcs.kernels.indirect), whose two flow functions (_FLOW_CALLED) have one fixed
# signature and are called through a pointer: the parameters arrive as one float vector B and are rebuilt by _q
# (views into B; the layout is this text's), then the model's flow (its own callables, the linear family or a
# fused flow map) runs on them. When every callable writes into its output (nothing returns an array), the two
# are compiled without numba's reference counting ({nrt} = ", _nrt=False"): their views into B and the kernel's
# borrowed arrays cost a call of NRT_incref/NRT_decref each otherwise, twelve a right-hand side (about 4 % of a run)
_FLOW_INDIRECT = '''

@njit(cache=_C, inline="always")
def _q(B):
    return {q}
'''


# the kernel's two flow functions (the shared kernel's: with B and _q(B); a kernel of its own's: with P): the flow
# inlined into one function each, which the kernel calls. A kernel of its own never inlines them itself: at its ten call sites of sig and four of rhs (RK4's
# stages) numba would copy the flow's IR into the loop, and that made a cold compile about 2.5 s longer with the
# same run time (the paper's case)
_FLOW_CALLED = '''

@njit(cache=_C{nrt})
def sig(t, x, zhat, mask, {B}, z, cin):
    _self._fsig(t, x, zhat, mask, {P}, z, cin)


@njit(cache=_C{nrt})
def rhs(t, x, zhat, mask, {B}, dx, z, cin):
    _self._frhs(t, x, zhat, mask, {P}, dx, z, cin)
'''


def indirect_params(kind, P):
    """``(B, q)``: the packed parameters ``P`` of a flow of ``kind`` (``"user"``, ``"linear"``, ``"fused"``) as
    one float vector and the expression that rebuilds ``P`` from it; ``None`` when a value cannot go."""
    if kind == "user":
        bp, dims = blob_params(P[:7]), P[7]
        parts = None if bp is None else bp[1]
    else:
        flat, dims = (P[:11], P[11]) if kind == "linear" else (P, None)
        bp = blob_params((tuple(flat),))
        parts = None if bp is None else [bp[1][0][1:-1].rstrip(",")]
    if bp is None:
        return None
    elems = [e for e in parts if e] + ([repr(tuple(int(d) for d in dims))] if dims is not None else [])
    return bp[0], "(" + ", ".join(elems) + ("," if len(elems) == 1 else "") + ")"


def blob_params(P):
    """``(B, expressions)``: the generic flow's seven packed parameters as one float vector ``B`` and the
    text that rebuilds each from it, or ``None`` when a value is not a float, a float array, a bool or a
    string (a typed dict, an integer array: the model then gets a kernel of its own)."""
    from ..compile.params import PREFIX

    B, exprs = _Packer("B", np.float64), []
    for p in P:
        if not isinstance(p, tuple):
            return None
        items = []
        for v in p:
            if isinstance(v, (bool, np.bool_)):
                items.append(repr(bool(v)))
            elif isinstance(v, str):
                items.append(repr(v))
            elif isinstance(v, float) or (isinstance(v, np.ndarray) and v.dtype == np.float64 and v.ndim >= 1):
                items.append(B.put(v))
            elif isinstance(v, (int, np.integer)):
                items.append(repr(int(v)))               # a constant of the text (a params tuple's placeholder)
            else:
                return None
        cls = type(p).__name__
        if cls.startswith(PREFIX):
            exprs.append(f"_pr.{cls}({', '.join(items)})")
        elif type(p) is tuple:
            exprs.append(f"({', '.join(items)}{',' if len(items) == 1 else ''})")
        else:
            return None
    return B.array(), exprs


class _Packer:
    """Values appended to one flat vector (``name``), each answered by the text that reads it back:
    ``B[3]`` for a number, ``B[3:7]`` for a 1-d array, ``B[3:9].reshape((2, 3))`` for more dimensions."""

    def __init__(self, name, dtype):
        self.name, self.dtype, self.parts, self.n = name, dtype, [], 0

    def put(self, v) -> str:
        a = np.asarray(v, dtype=self.dtype)
        self.parts.append(a.ravel())
        o, self.n = self.n, self.n + a.size
        if a.ndim == 0:
            return f"{self.name}[{o}]"
        e = f"{self.name}[{o}:{self.n}]"
        return e if a.ndim == 1 else f"{e}.reshape({tuple(int(d) for d in a.shape)!r})"

    def array(self):
        return np.ascontiguousarray(np.concatenate(self.parts) if self.parts else np.zeros(0), dtype=self.dtype)


def blob_pieces(pieces):
    """``((HB, HI), text)``: the user pieces' ``self`` fields and layouts in one float and one integer vector,
    and the functions ``_s{k}(HP)``/``_l{k}(HP)`` that rebuild them; ``None`` when a field cannot go (a
    bool array)."""
    from ..compile.layout import FIELDS

    HB, HI, text = _Packer("HB", np.float64), _Packer("HI", np.int64), []
    for k, p in enumerate(pieces):
        if p.self_value is not None:
            items = []
            for v in p.self_value:
                if isinstance(v, (bool, np.bool_)) or isinstance(v, str):
                    items.append(repr(bool(v) if not isinstance(v, str) else v))
                elif isinstance(v, (int, np.integer)) or (isinstance(v, np.ndarray) and v.dtype == np.int64):
                    items.append(HI.put(v))
                elif isinstance(v, (float, np.floating)) or (isinstance(v, np.ndarray) and v.dtype == np.float64):
                    items.append(HB.put(v))
                else:
                    return None
            text += ["", "", "@njit(cache=_C, inline=\"always\")", f"def _s{k}(HP):", "    HB, HI = HP",
                     f"    return _pc.{type(p.self_value).__name__}({', '.join(items)})"]
        if p.layout is not None:
            items = [HI.put(getattr(p.layout, f)) for f in FIELDS]
            text += ["", "", "@njit(cache=_C, inline=\"always\")", f"def _l{k}(HP):", "    HB, HI = HP",
                     f"    return _lay.PackedLayout({', '.join(items)})"]
    return (HB.array(), HI.array()), text


#: the seven callables of the generic flow, in the order of ``flow[1]`` (the names of ``nqcs-shape`` errors)
_ROLES = ("plant dynamics", "plant output", "reference dynamics", "reference output", "feedforward output",
          "controller dynamics", "controller output")

# each callable in the in-place form the flow calls, g(t, x, u, p, out): nqcs's own in-place twins as they are
_INTO = '''
g{k} = f{k}
'''

# a user function rewritten into the in-place form (nqcs.compile.inplace): its text, compiled against the
# globals of the user's module
_INPLACE = '''

{text}


_ip{k} = _inpl.rebind(_ip{k}, {g}, __name__)
f{k} = njit(cache=_C{bc})(_ip{k})
g{k} = f{k}
'''

# a callable that returns its value: copied into out after a check of its length (never read past it)
_RETURNS = '''

@njit(inline="always", cache=_C)
def g{k}(t, x, u, p, out):
    r = f{k}(t, x, u, p)
    if r.size != out.size:
        raise ValueError("nqcs-shape: {role}")
    for i in range(out.size):
        out[i] = r[i]
'''


_HOOKS = ("rhs", "sig", "hw", "hphi", "hgam", "hsel", "hq")      # the body's first seven parameters
_BODY: list = []


def _body():
    """``(parameters, body lines, the fast module's names it reads)`` of :func:`nqcs.kernels.fast._kernel_body`."""
    if not _BODY:
        from ..compile import syntax
        from . import fast

        src = inspect.getsource(fast._kernel_body)
        fn = syntax.parse(src).body[0]
        params = [a.arg for a in fn.args.args]
        assert tuple(params[:7]) == _HOOKS, params[:7]
        body = "\n".join(src.splitlines()[fn.body[1].lineno - 1:])          # after the docstring
        assert body.count("_WITH_RK45") == 1 and body.count("_STATIC_NX") == 2
        assert [body.count(tok) for tok in fast.USER_TOKENS] == [1, 2, 2, 2, 1], fast.USER_TOKENS
        codes, names = [fast._kernel_body.__code__], set()
        while codes:                                                       # and its nested code, if any
            c = codes.pop()
            names.update(c.co_names)
            codes += [k for k in c.co_consts if inspect.iscode(k)]
        names = sorted(n for n in names & set(vars(fast)) if n not in ("_WITH_RK45", "_STATIC_NX") + fast.USER_TOKENS
                       and not n.startswith("__"))
        assert not set(names) & set(_HOOKS + ("kernel", "kernel_rk45", "_self", "_b", "_C")), names
        _BODY.append((params, body, names))
    return _BODY[0]


#: the roles of user pieces (:class:`nqcs.compile.pieces.Piece`), each with the token of its branches in the
#: kernel body (:data:`nqcs.kernels.fast.USER_TOKENS`, in this order)
ROLE_TOKENS = (("select", "_USER_SEL"), ("gamma", "_USER_GAM"), ("w", "_USER_W"), ("phi", "_USER_PHI"),
               ("quant", "_USER_Q"))
ALL_ROLES = frozenset(r for r, _ in ROLE_TOKENS)


def _with_roles(body: str, roles) -> str:
    """``body`` with the branches of the user pieces of the roles not in ``roles`` pruned (their tokens False)."""
    for role, tok in ROLE_TOKENS:
        body = body.replace(tok, str(role in roles))
    return body


def _kernel_text(indirect: bool, nx: int = 0, roles=ALL_ROLES) -> str:
    """The module's kernels, ``kernel`` (RK4 only) and ``kernel_rk45``, each the text of
    :func:`nqcs.kernels.fast._kernel_body` (one function for numba: no wrapper around a compiled body).

    ``indirect``: the seven functions arrive as first-class function arguments (the shared kernel, which
    also has ``kernel_lean`` and ``kernel_rk45_lean`` for models without user pieces, each compiled at its
    first use); else they are the module's attributes, read as ``_self.rhs`` (a module attribute that is a
    dispatcher is lowered without a pointer: the kernel stays cacheable). ``nx``: the state's length where
    the flow fixes it (0: read from the state). ``roles``: the roles of the model's user pieces (the branches
    of the others are pruned, :data:`ROLE_TOKENS`); the shared kernel's ``kernel``/``kernel_rk45`` keep all.
    """
    params, body, names = _body()
    body = body.replace("_STATIC_NX", str(int(nx)))
    out = [f"from nqcs.kernels.fast import {', '.join(names)}  # noqa: F401 - the names the kernel body reads"]
    entries = [("kernel", False, roles), ("kernel_rk45", True, roles)]
    if indirect:
        entries += [("kernel_lean", False, ()), ("kernel_rk45_lean", True, ())]
    for name, rk45, with_roles in entries:
        pre = [] if indirect else [f"    {h} = _self.{h}" for h in _HOOKS]
        # the packed parameters outlive the call: used borrowed, without reference counting (kernels._borrow)
        pre += ["    P = _b(P)", "    HP = _b(HP)"]
        args = params if indirect else params[7:]
        out.append(f"\n\n@njit(cache=_C, nogil=True)\ndef {name}({', '.join(args)}):\n" + "\n".join(pre) + "\n"
                   + _with_roles(body.replace("_WITH_RK45", str(rk45)), with_roles))
    return "\n".join(out) + "\n"


class _Refs:
    """Module-level names for the objects a generated module calls: imported when possible, else injected."""

    def __init__(self):
        self.imports, self.inject, self.lines, self.modules, self.why = {}, {}, [], [], None
        self.objects = []

    def globals_of(self, name, fn) -> str:
        """The expression of ``fn``'s module namespace in the generated text (injected when not importable)."""
        ref, why = _ref(fn)
        self.objects.append(fn)
        if ref is not None:
            alias = self.imports.setdefault(ref[0], f"_m{len(self.imports)}")
            self.modules.append(ref[0])
            return f"{alias}.__dict__"
        self.why = self.why or why
        self.inject[f"_o_{name}"] = fn.__globals__
        return f"_o_{name}"

    def add(self, name, python, compiled=None, inline=False):
        """``name = <compiled>`` if importable as it is, else ``njit(<python>)``, else the object injected.

        A plain function gets a dispatcher of this module's own, not cached by numba by itself: numba would
        key that cache on the function's file alone, so an edit of a helper module it calls, or of a global
        it reads, would be served stale; this module's cache is keyed by :func:`_code_digest` instead.
        """
        why = None
        code = getattr(python, "__code__", None)
        if code is not None and code.co_flags & (inspect.CO_VARARGS | inspect.CO_VARKEYWORDS):
            inline = False                 # numba's inliner takes no *args, **kwargs
        jit = 'njit(inline="always")' if inline else "njit"
        for obj in (compiled, python):
            if obj is None:
                continue
            ref, why_ = _ref(obj)
            if ref is not None:
                mod, path = ref
                alias = self.imports.setdefault(mod, f"_m{len(self.imports)}")
                self.modules.append(mod)
                self.objects.append(obj)
                expr = f"{alias}.{path}"
                self.lines.append(f"{name} = {expr}" if hasattr(obj, "py_func") else f"{name} = {jit}({expr})")
                return
            why = why or why_
        self.why = self.why or why
        # a plain function is injected as it is and compiled here, in this module: the twin nqcs tried it with
        # (pack._twin_user) may come from numba's disk cache, which checks the function's file and bytecode but
        # not the globals it froze (a global of a function in __main__ edited between two processes ran stale)
        plain = python is not None and not hasattr(python, "py_func")
        obj = python if plain else (compiled if compiled is not None else python)
        self.inject[f"_o_{name}"] = obj
        self.lines.append(f"{name} = _o_{name}" if hasattr(obj, "py_func") else f"{name} = {jit}(_o_{name})")


def _hooks(pieces, indirect=False):
    """The text of the five hook functions (or aliases of the no-op hooks).

    ``indirect``: for the shared kernel (:mod:`nqcs.kernels.indirect`): every hook is a function of its own
    (no-op ones too), and a piece's ``self`` and layout are rebuilt from the two vectors ``HP = (HB, HI)``
    by the ``_s{k}``/``_l{k}`` functions of :func:`blob_pieces`.
    """
    out = []
    by = {r: [(k, p) for k, p in enumerate(pieces) if p.role == r] for r in ("w", "phi", "gamma", "select", "quant")}

    def head(name, args, role):
        if not by[role]:
            if indirect:
                out.extend(["", "", "@njit(cache=_C)", f"def {name}({args}):", f"    return {_NO_RETURN[name]}"])
            else:
                out.append(f"{name} = {_NO_HOOKS[name]}")
            return False
        # inlined into the kernel where it is called (one site each): as a call, the piece's layout and fields
        # (HP, a tuple of arrays passed field by field) made a user W on the arms about 0.17x of the hand-written
        # loop dearer (benchmarks/ratios.py, user_w_s); the shared kernel calls its hooks through pointers
        out.extend(["", "", "@njit(cache=_C)" if indirect else '@njit(cache=_C, inline="always")',
                    f"def {name}({args}):"])
        return True

    def me(k, p):
        return f"{me_(k)}, " if p.self_value is not None else ""

    def me_(k):
        return f"_s{k}(HP)" if indirect else f"HP[{k}][1]"

    def lay(k):
        return f"_l{k}(HP)" if indirect else f"HP[{k}][0]"

    if head("hw", "i, e, mu, m, kappa, HP", "w"):
        for k, p in by["w"]:
            out += [f"    if i == {p.index}:", f"        return float(u{k}({me(k, p)}e, mu, m, kappa, 0, {lay(k)}))"]
        out.append("    return 0.0")
    if head("hphi", "i, z, HP", "phi"):
        for k, p in by["phi"]:
            out += [f"    if i == {p.index}:", f"        return float(u{k}({me(k, p)}z, {lay(k)}))"]
        out.append("    return 0.0")
    if head("hgam", "i, z, e, mu, m, kappa, HP", "gamma"):
        for k, p in by["gamma"]:
            out += [f"    if i == {p.index}:",
                    f"        return float(u{k}({me_(k)}, z, e, mu, m, kappa, {lay(k)}))"]
        out.append("    return 0.0")
    if head("hsel", "i, S, kappa, errs, HP", "select"):
        for k, p in by["select"]:
            out.append(f"    if i == {p.index}:")
            if p.state == "none":
                out.append(f"        node, _st = u{k}({me_(k)}, None, kappa, errs)")
            elif p.state == "int":
                out += [f"        node, st = u{k}({me_(k)}, np.int64(S[i, 0]), kappa, errs)", "        S[i, 0] = st"]
            elif p.state == "float":
                out += [f"        node, st = u{k}({me_(k)}, S[i, 0], kappa, errs)", "        S[i, 0] = st"]
            else:
                out += [f"        node, st = u{k}({me_(k)}, S[i, :{p.n_state}].copy(), kappa, errs)",
                        f"        for q in range({p.n_state}):", "            S[i, q] = st[q]"]
            out.append("        return np.int64(node)")
        out.append("    return np.int64(0)")
    if head("hq", "nd, v, HP", "quant"):
        for k, p in by["quant"]:
            out += [f"    if nd == {p.index}:", f"        return _fast.as_f64(u{k}({me_(k)}, v))"]
        out.append("    return v")
    return out


_INPLACE_TEXT: dict = {}   # (function, code, index, sizes) -> its rewritten text (nqcs.compile.inplace), per process


def _inplace_text(fn, k, sizes):
    from ..compile.inplace import inplace_source

    # the function object itself (its globals decide what its names are) and its code (which may be replaced)
    key = (fn, getattr(fn, "__code__", None), k, sizes)
    if key[1] is None:
        return None
    if key not in _INPLACE_TEXT:
        _INPLACE_TEXT[key] = inplace_source(fn, f"_ip{k}", sizes)
    return _INPLACE_TEXT[key]


def build_kernel(flow, pieces=(), inplace=(), nx=0, inline=True):
    """The kernel module for a closed loop and its user pieces; returns ``(module, note)``.

    ``flow``: ``("linear",)``, ``("fused", rhs, signals)`` (a registered fused flow map) or
    ``("user", python_pieces, compiled, into)``: the model's seven callables (plant dynamics/output,
    reference dynamics/output, feedforward output, controller dynamics/output), their numba
    forms (:func:`nqcs.compile.pack._twin`) and whether each writes into ``out`` (else it returns its
    value and is wrapped); or ``("indirect", one of those, q, piece_text)``: only the seven functions
    the shared kernel calls through pointers (:mod:`nqcs.kernels.indirect`), ``q`` the expression that
    rebuilds the flow's parameters from one float vector (:func:`indirect_params`) and ``piece_text``
    that of :func:`blob_pieces`. ``pieces``: :class:`nqcs.compile.pieces.Piece`
    objects; piece ``k`` is the module's ``u{k}``, called with ``HP[k] = (layout, self)``. The
    module's ``kernel(P, HP, S, *args)`` runs :func:`nqcs.kernels.fast._kernel_body`.

    ``inplace[k] = (n_x, n_u, n_out)``: user function ``k`` (a function returning a new array, with these
    lengths of its state, input and value) is written into the module in its in-place form where it can be
    (:mod:`nqcs.compile.inplace`); ``None`` or a short tuple: not. The module's ``INPLACE`` lists the
    indices rewritten, for :func:`nqcs.compile.pack.check_inplace`. ``inline``: the pieces that are plain
    functions are inlined into their hooks (numba's ``inline="always"``); :func:`nqcs.compile.pack.prepare`
    builds the module again without, should numba fail to inline one.
    """
    refs = _Refs()
    body, done = [], []
    indirect = flow[0] == "indirect"
    inner = flow[1] if indirect else flow
    rhs, sig = "_frhs", "_fsig"           # the flow; the kernel calls it through rhs/sig (below)
    if inner[0] == "linear":
        body += [f"{rhs} = _nbf.linear_rhs", f"{sig} = _nbf.linear_signals"]
    elif inner[0] == "fused":
        refs.add(rhs, None, inner[1])
        refs.add(sig, None, inner[2])
    else:
        for k, (py, nb, into) in enumerate(zip(inner[1], inner[2], inner[3])):
            # only a user function compiled as it is (not one with a registered twin)
            sz = inplace[k] if k < len(inplace) else None
            ip = (None if into or sz is None or getattr(nb, "py_func", None) is not py
                  else _inplace_text(py, k, tuple(sz)))
            if ip is not None:
                body.append(_INPLACE.format(k=k, text=ip[0], g=refs.globals_of(f"G{k}", py),
                                            bc=", boundscheck=True" if ip[1] else ""))
                done.append(k)
                continue
            refs.add(f"f{k}", py, nb)
            body.append((_INTO if into else _RETURNS).format(k=k, role=_ROLES[k]))
        body.append(_FLOW_USER.format(rhs=rhs, sig=sig))
        body.append(f"\nINPLACE = {tuple(done)!r}")
    if indirect:
        in_place = inner[0] == "user" and all(into or k in done for k, into in enumerate(inner[3]))
        body.append(_FLOW_INDIRECT.format(q=flow[2]))
        body.append(_FLOW_CALLED.format(nrt=", _nrt=False" if in_place else "", B="B", P="_q(B)"))
    else:
        body.append(_FLOW_CALLED.format(nrt="", B="P", P="P"))
    for k, p in enumerate(pieces):
        # a plain function is inlined into its hook (``inline``), and so into the kernel: called, a user W with
        # numpy temporaries cost about 4 % more of the paper's case (user_w_s); a user's own dispatcher is
        # called as it is (its options are the user's)
        refs.add(f"u{k}", p.fn, p.fn if hasattr(p.fn, "py_func") else None, inline=inline)
    if indirect:
        body += flow[3]                      # _s{k}/_l{k}: each piece's self and layout from HP = (HB, HI)
        body += _hooks(pieces, indirect=True)
    else:
        body += _hooks(pieces)
        body.append(_kernel_text(indirect=False, nx=nx if inner[0] == "fused" else 0,
                                 roles=frozenset(p.role for p in pieces)))
    cached = not refs.inject
    head = [_HEADER] + [f"import {m} as {a}" for m, a in refs.imports.items()]
    text = "\n".join(head + ["", f"_C = {cached}", "_self = sys.modules[__name__]"] + refs.lines + body)
    if cached:
        key = hashlib.sha256((_source_hash(refs.modules) + _code_digest(refs.objects) + text).encode()).hexdigest()[:24]
        try:
            mod = _load(text, key, notice="the functions of this model, once on this machine (a few seconds"
                        if indirect else True)
            return mod, f"cached: {mod.__file__}"
        except OSError as err:
            note = f"per process (not cached): cannot write to {cache_dir()}: {err}"
            text = text.replace("_C = True", "_C = False")
    else:
        note = f"per process (not cached): {refs.why}"
    # the injected objects by identity, and what numba freezes of them when it compiles (their code, closure
    # cells and globals): the same function object with an edited cell needs a module of its own
    pkey = (text, tuple(id(o) for o in refs.inject.values()),
            _code_digest([o for o in refs.inject.values() if not isinstance(o, dict)] + refs.objects))
    if pkey not in _PP:
        import types
        import warnings

        from ..errors import CompileNotice

        warnings.warn(CompileNotice(f"nqcs: compiling the functions of this model for this process only, a few "
                                    f"seconds in every process ({refs.why}; define them in a module to compile "
                                    "them once per machine)"), stacklevel=user_stacklevel())

        name = f"nqcs_kernel_pp{len(_PP)}"
        mod = types.ModuleType(name)
        mod.__dict__.update(refs.inject)
        sys.modules[name] = mod
        exec(compile(text, f"<{name}>", "exec"), mod.__dict__)  # noqa: S102 - nqcs's own generated text
        _PP[pkey] = (mod, tuple(refs.inject.values()))        # the objects kept alive: their ids are the key
    return _PP[pkey][0], note



def indirect_module():
    """The module of the kernel shared by every model of user functions (:mod:`nqcs.kernels.indirect`):
    generated, keyed by nqcs's kernel sources like the others, and compiled once per machine."""
    text = "\n".join([_HEADER, "", "_C = True", "_self = sys.modules[__name__]", _kernel_text(indirect=True)])
    key = hashlib.sha256((_source_hash([]) + text).encode()).hexdigest()[:24]
    # no notice here: each entry is announced when it is compiled (kernels.indirect.announce), since the module's
    # four entries compile one at a time, at their first use, and the module on disk says nothing of them
    return _load(text, key, notice=False)
