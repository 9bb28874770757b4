"""The in-place form of a user function that returns a new array: ``f(t, x, u, p)`` rewritten as
``f(t, x, u, p, out)``, so that the compiled engine allocates nothing per call.

A user's dynamics or output returns a fresh array (``np.array([...])``): in compiled code that is a heap
allocation, a free and their reference counts at every right-hand side, three or four times a step; it
was most of the run time of the paper's example written as Python functions (``generic_user_s``: 33 ms,
of which about 20 ms went to allocations). nqcs rewrites the function's source (:mod:`ast`) into the form
that writes into the kernel's own vector, for three shapes of ``return`` only, and keeps the returning
form (called, then copied after a length check) for anything else. ``n_out`` is the length of ``out``:

``return np.array([e0, ..., e_{n_out-1}])`` (or ``np.asarray``, a tuple, ``dtype=float``)
    the elements are evaluated in order into temporaries, then written: ``out[0] = e0`` ...
``v = np.empty(n_out)`` / ``np.zeros(n_out)`` as a top-level statement (``n_out`` a literal), and ``return v``
    ``v`` *is* ``out`` (zeroed for ``np.zeros``). Such a function is compiled with bounds checks: its own
    writes into ``v`` are at indices it computes, and a write past ``out`` raises ``IndexError`` (as in
    the reference engine) instead of changing the kernel's next values. Only one buffer may be returned
``return x.copy()`` / ``np.copy(u)`` of the state or input parameter (never rebound) of ``n_out`` values
    a loop of ``n_out`` copies

Each ``return`` must show from its text alone that it gives ``n_out`` values, so that the rewritten
function has no check that could raise: a numba function that may raise pays reference counting on
every array it receives, which cost as much as the allocation saved. The function must be a plain,
module-level function of four positional parameters without a closure, decorator, nested function or
``global`` statement, in which the numpy module's name is not rebound, and whose file compiles to
exactly the code object in memory (a file edited after import keeps the returning form). The kernel
module (:mod:`nqcs.kernels.generated`) holds the rewritten text, compiled against the user module's
globals (:func:`rebind`), and checks it against the function itself at two trial points before using it
(:func:`nqcs.compile.pack.check_inplace`).
"""
from __future__ import annotations

import ast
import inspect
import struct
import tokenize
import types

import numpy as np

from . import syntax

__all__ = ["inplace_source", "rebind", "OUT"]

#: the name of the appended output parameter (a user function whose names start with ``_nqcs_`` is not rewritten)
OUT = "_nqcs_out"


def rebind(fn, globals_, module_name):
    """``fn`` (defined by a generated module's text) with ``globals_``, the user module's namespace, as its
    globals: the rewritten text reads the names the user's function reads. ``__module__`` stays the
    generated module's, whose file holds the text (numba's cache files are named after that file)."""
    out = types.FunctionType(fn.__code__, globals_, fn.__name__)
    out.__module__ = module_name
    return out


def _same_code(a, b) -> bool:
    """``a`` and ``b`` are the same code: bytecode, names and constants, the constants compared by their
    values *and* kinds (``0.0`` is not ``-0.0``, ``1`` is not ``True``: Python's ``==`` says they are)."""
    return (a.co_code == b.co_code and a.co_names == b.co_names and a.co_varnames == b.co_varnames
            and a.co_freevars == b.co_freevars and a.co_cellvars == b.co_cellvars
            and a.co_argcount == b.co_argcount and a.co_kwonlyargcount == b.co_kwonlyargcount
            and _same_const(a.co_consts, b.co_consts))


def _same_const(x, y) -> bool:
    if type(x) is not type(y):
        return False
    if isinstance(x, types.CodeType):
        return _same_code(x, y)
    if isinstance(x, float):
        return struct.pack("<d", x) == struct.pack("<d", y)         # by its bits: signed zeros, NaNs
    if isinstance(x, complex):
        return _same_const(x.real, y.real) and _same_const(x.imag, y.imag)
    if isinstance(x, tuple):
        return len(x) == len(y) and all(_same_const(a, b) for a, b in zip(x, y))
    if isinstance(x, frozenset):
        key = lambda v: (type(v).__name__, repr(v))  # noqa: E731 - repr tells -0.0 from 0.0
        return sorted(map(key, x)) == sorted(map(key, y))
    return x == y


def _parse(fn):
    """The function's definition (an ast.FunctionDef) when its source is the code in memory, else None."""
    if type(fn) is not types.FunctionType or fn.__closure__ or fn.__name__ == "<lambda>":
        return None
    code = fn.__code__
    if fn.__qualname__ != fn.__name__ or code.co_argcount != 4 or code.co_kwonlyargcount or code.co_posonlyargcount:
        return None
    if code.co_flags & (inspect.CO_VARARGS | inspect.CO_VARKEYWORDS | inspect.CO_GENERATOR | inspect.CO_COROUTINE):
        return None
    # the whole file, as Python compiled it (a function compiled alone differs in its bytecode)
    try:
        with tokenize.open(code.co_filename) as fh:
            tree = syntax.parse(fh.read())
        mod = syntax.compile_tree(tree, code.co_filename, "exec", dont_inherit=True)
    except (OSError, SyntaxError, ValueError, UnicodeDecodeError):
        return None
    defs = [st for st in tree.body if isinstance(st, ast.FunctionDef) and st.name == fn.__name__
            and st.lineno == code.co_firstlineno]
    got = [c for c in mod.co_consts if isinstance(c, types.CodeType) and c.co_name == fn.__name__
           and c.co_firstlineno == code.co_firstlineno]
    if len(defs) != 1 or len(got) != 1 or defs[0].decorator_list or not _same_code(got[0], code):
        return None
    fd = defs[0]
    return fd


def _is_np(node, names, fn) -> bool:
    """``node`` is ``<numpy module>.<one of names>`` (the module as the function's globals name it)."""
    return (isinstance(node, ast.Attribute) and node.attr in names and isinstance(node.value, ast.Name)
            and fn.__globals__.get(node.value.id) is np)


def _float_kw(call, fn) -> bool:
    """No keyword, or only ``dtype=float`` / ``dtype=<np>.float64``."""
    for kw in call.keywords:
        v = kw.value
        if kw.arg != "dtype":
            return False
        if not ((isinstance(v, ast.Name) and v.id == "float" and "float" not in fn.__globals__)
                or _is_np(v, ("float64", "double"), fn)):
            return False
    return True


def _literal_int(node):
    return node.value if isinstance(node, ast.Constant) and type(node.value) is int else None


def inplace_source(fn, name: str, sizes):
    """``(text, checked)``: the text of ``def <name>(t, x, u, p, _nqcs_out)``, ``fn`` writing its value
    into ``_nqcs_out``, and whether it must be compiled with bounds checks (it returns a buffer, into
    which it writes at indices of its own); ``None`` when ``fn`` is not of a shape rewritten here (see
    the module). ``sizes = (n_x, n_u, n_out)``:
    the lengths of ``x``, ``u`` and ``out`` in every call; each rewritten ``return`` must be seen to give
    ``n_out`` values from its text alone, so that the rewritten function needs no check that could raise
    (a function that may raise pays numba's reference counting on every array it receives)."""
    fd = _parse(fn)
    if fd is None:
        return None
    n_x, n_u, n_out = sizes
    params = [a.arg for a in fd.args.args]
    stores, returns, bad = {}, [], False
    for node in ast.walk(fd):
        if node is fd:
            continue
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef, ast.Global,
                             ast.Nonlocal, ast.Yield, ast.YieldFrom, ast.Await)):
            bad = True
        elif isinstance(node, ast.Name):
            if node.id.startswith("_nqcs_"):
                bad = True
            if isinstance(node.ctx, (ast.Store, ast.Del)):
                stores[node.id] = stores.get(node.id, 0) + 1
        elif isinstance(node, ast.Return):
            returns.append(node)
    if bad or not returns:
        return None
    np_names = [n for n, v in fn.__globals__.items() if v is np]
    if any(n in stores or n in params for n in np_names):
        return None          # the numpy module's name rebound locally: its calls are not numpy's
    # the buffers: `v = np.empty(n_out)` / `np.zeros(n_out)` at the top level of the body, v assigned nowhere else
    buffers = {}
    for st in fd.body:
        if (isinstance(st, ast.Assign) and len(st.targets) == 1 and isinstance(st.targets[0], ast.Name)
                and isinstance(st.value, ast.Call) and _is_np(st.value.func, ("empty", "zeros"), fn)
                and len(st.value.args) == 1 and _literal_int(st.value.args[0]) == n_out and _float_kw(st.value, fn)):
            v = st.targets[0].id
            if stores.get(v) == 1 and v not in params:
                buffers[v] = st
    # x.copy() / np.copy(x) of the state or input parameter, never rebound, of n_out values
    copyable = {params[1]: n_x, params[2]: n_u}
    plan = {}                # each return -> what replaces it: ("elems", its elements), ("buffer",), ("copy", name)
    for r in returns:
        v = r.value
        if (isinstance(v, ast.Call) and _is_np(v.func, ("array", "asarray"), fn) and len(v.args) == 1
                and isinstance(v.args[0], (ast.List, ast.Tuple)) and len(v.args[0].elts) == n_out
                and not any(isinstance(e, ast.Starred) for e in v.args[0].elts) and _float_kw(v, fn)):
            plan[r] = ("elems", v.args[0].elts)
        elif isinstance(v, ast.Name) and v.id in buffers:
            plan[r] = ("buffer", v.id)
        elif isinstance(v, ast.Call) and not v.keywords:
            src = (v.func.value if isinstance(v.func, ast.Attribute) and v.func.attr == "copy" and not v.args
                   else v.args[0] if _is_np(v.func, ("copy",), fn) and len(v.args) == 1 else None)
            if not (isinstance(src, ast.Name) and copyable.get(src.id) == n_out and src.id not in stores):
                return None
            plan[r] = ("copy", src.id)
        else:
            return None
    used = {what[1] for what in plan.values() if what[0] == "buffer"}
    if len(used) > 1:
        return None          # two buffers returned on different paths: both cannot be out
    line = lambda text: syntax.parse(text).body[0]  # noqa: E731
    done = []

    def ret(r):
        kind, what = plan[r]
        done.append(r)
        if kind == "elems":            # evaluated in order, then written
            st = [ast.Assign(targets=[ast.Name(f"_nqcs_t{k}", ast.Store())], value=e) for k, e in enumerate(what)]
            st += [line(f"{OUT}[{k}] = _nqcs_t{k}") for k in range(len(what))]
        elif kind == "copy":
            st = [line(f"for _nqcs_i in range({n_out}):\n    {OUT}[_nqcs_i] = {what}[_nqcs_i]")]
        else:                          # the buffer is out already
            st = []
        return st + [ast.Return(value=None)]

    def block(body):
        out = []
        for st in body:
            if st in buffers.values() and st.targets[0].id in used:
                out.append(line(f"{st.targets[0].id} = {OUT}"))
                if st.value.func.attr == "zeros":
                    out.append(line(f"{OUT}[:] = 0.0"))
                continue
            if isinstance(st, ast.Return):
                out.extend(ret(st))
                continue
            for field in ("body", "orelse", "finalbody"):
                if isinstance(getattr(st, field, None), list):
                    setattr(st, field, block(getattr(st, field)))
            for h in getattr(st, "handlers", ()) or ():          # try / try*
                h.body = block(h.body)
            for c in getattr(st, "cases", ()) or ():             # match
                c.body = block(c.body)
            out.append(st)
        return out

    fd.body = block(fd.body)
    if len(done) != len(returns):
        return None          # a return this walk did not reach (a statement of a kind it does not know)
    fd.name = name
    # the parameters alone: annotations and defaults would be evaluated where the text is executed (the
    # generated module), not in the user's module
    fd.args = ast.arguments(posonlyargs=[], args=[ast.arg(a) for a in params] + [ast.arg(OUT)], vararg=None,
                            kwonlyargs=[], kw_defaults=[], kwarg=None, defaults=[])
    fd.returns = None
    fd.type_comment = None
    return ast.unparse(ast.fix_missing_locations(fd)), bool(used)
