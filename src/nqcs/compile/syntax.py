"""``parse`` and ``compile_tree``: :func:`ast.parse` and :func:`compile` of a tree, safe in threads.

CPython 3.11 before 3.11.8 (and 3.12.0) keeps the depth counter of its AST conversion in one place per
interpreter, not per thread (CPython gh-106905). Two threads that convert a tree at the same time
(``ast.parse``, or ``compile`` of a tree) can make each other fail with ``SystemError: AST constructor
recursion depth mismatch``. nqcs parses source when it builds a kernel for user functions
(:mod:`nqcs.compile.inplace`, :mod:`nqcs.kernels.generated`), and so does numba, when it compiles an
array expression (``numba.np.ufunc.array_exprs``), under its global compiler lock. A Dask worker runs
several tasks in threads: one run of a study was stored as an error with that message.

Both functions here hold numba's compiler lock (re-entrant: a caller already inside a numba compile
keeps it), so nqcs never converts a tree while numba or nqcs does in another thread, and retry the
rare mismatch caused by some other library's parse a few times, since the counter is balanced again
once both conversions end.
"""
from __future__ import annotations

import ast
import time

__all__ = ["parse", "compile_tree", "RETRIES"]

#: further tries after a ``SystemError`` of the race (each after a short sleep)
RETRIES = 4


def _race(exc: BaseException) -> bool:
    return isinstance(exc, SystemError) and "recursion depth mismatch" in str(exc)


def _locked(fn, *args, **kwargs):
    from numba.core.compiler_lock import global_compiler_lock

    for k in range(RETRIES + 1):
        try:
            with global_compiler_lock:
                return fn(*args, **kwargs)
        except SystemError as exc:
            if not _race(exc) or k == RETRIES:
                raise
        time.sleep(0.001 * (k + 1))
    raise AssertionError("unreachable")  # pragma: no cover


def parse(source, filename="<unknown>", mode="exec"):
    """:func:`ast.parse` under numba's compiler lock, retried after the threads' race (module docstring)."""
    return _locked(ast.parse, source, filename, mode)


def compile_tree(tree, filename, mode="exec", **kwargs):
    """:func:`compile` of an AST under numba's compiler lock, retried after the threads' race."""
    return _locked(compile, tree, filename, mode, **kwargs)
