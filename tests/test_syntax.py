"""nqcs's parses of source (kernels for user functions) hold numba's compiler lock and retry the
threads' race of CPython 3.11 < 3.11.8 (``SystemError: AST constructor recursion depth mismatch``), which
once stored a run of a study on a Dask worker as an error."""
from __future__ import annotations

import ast

import pytest
from numba.core.compiler_lock import global_compiler_lock

from nqcs.compile import inplace, syntax

RACE = "AST constructor recursion depth mismatch (before=69, after=63)"


def _flaky(monkeypatch, fails, message=RACE):
    """ast.parse failing ``fails`` times with ``message``, then the real one; records the lock's state."""
    real, seen = ast.parse, []

    def parse(*a, **k):
        seen.append(global_compiler_lock.is_locked())
        if len(seen) <= fails:
            raise SystemError(message)
        return real(*a, **k)

    monkeypatch.setattr(ast, "parse", parse)
    return seen


def test_parse_retries_the_race_and_holds_numbas_compiler_lock(monkeypatch):
    seen = _flaky(monkeypatch, 2)
    tree = syntax.parse("x = 1 + 2")
    assert isinstance(tree.body[0], ast.Assign)
    assert seen == [True, True, True]
    assert not global_compiler_lock.is_locked()


def test_parse_gives_up_after_its_retries(monkeypatch):
    seen = _flaky(monkeypatch, syntax.RETRIES + 1)
    with pytest.raises(SystemError, match="recursion depth mismatch"):
        syntax.parse("x = 1")
    assert len(seen) == syntax.RETRIES + 1


def test_another_system_error_is_not_retried(monkeypatch):
    seen = _flaky(monkeypatch, 1, message="something else")
    with pytest.raises(SystemError, match="something else"):
        syntax.parse("x = 1")
    assert len(seen) == 1


def test_compile_tree_retries_the_race(monkeypatch):
    import builtins

    tree = ast.parse("y = 3")
    real, calls = builtins.compile, []

    def comp(*a, **k):
        calls.append(global_compiler_lock.is_locked())
        if len(calls) == 1:
            raise SystemError(RACE)
        return real(*a, **k)

    monkeypatch.setattr(builtins, "compile", comp)
    code = syntax.compile_tree(tree, "<t>")
    monkeypatch.undo()
    ns = {}
    exec(code, ns)  # noqa: S102
    assert ns["y"] == 3 and calls == [True, True]


def test_the_in_place_rewrite_survives_the_race(monkeypatch, tmp_path):
    """The in-place form of a user function (found by parsing the function's file) is the same with the race."""
    import importlib.util

    f = tmp_path / "racemod.py"
    f.write_text("import numpy as np\n\n\ndef f(t, x, u, p):\n    return np.array([x[1], -x[0] + u[0]])\n")
    spec = importlib.util.spec_from_file_location("racemod", f)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    want = inplace.inplace_source(mod.f, "_ip0", (2, 1, 2))
    assert want is not None and "_nqcs_out[1]" in want[0]
    seen = _flaky(monkeypatch, 1)
    assert inplace.inplace_source(mod.f, "_ip0", (2, 1, 2)) == want
    assert seen[:2] == [True, True]


def test_the_compile_memories_are_bounded_and_forget_all_at_once():
    from nqcs.compile import model, pack
    from nqcs.compile.memo import Memo

    m = Memo(3)
    for k in range(3):
        m.add(k)
    m[1] = "again"                       # an existing key never clears
    assert dict(m) == {0: True, 1: "again", 2: True}
    m.add(3)
    assert dict(m) == {3: True}
    assert all(isinstance(x, Memo) and x.limit == 256 for x in (model._PROBED, pack._TRIED, pack._PIECES_TRIED))
