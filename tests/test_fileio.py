"""Every file nqcs writes: atomic (never half a file), the permissions of a plain open, standard JSON."""
import json
import math
import os
import stat

import numpy as np
import pytest

from nqcs.fileio import dumps_json, save_figure, write_json, write_text


def _full_disk(monkeypatch):
    def boom(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", boom)


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def test_new_files_get_the_umask_mode_and_replaced_files_keep_theirs(tmp_path, umask_027):
    import matplotlib.pyplot as plt

    fig, _ = plt.subplots()
    for f, write in ((tmp_path / "a.json", lambda p: write_json(p, {"x": 1})),
                     (tmp_path / "a.html", lambda p: write_text(p, "<p>x</p>")),
                     (tmp_path / "a.png", lambda p: save_figure(fig, p))):
        write(f)
        assert stat.S_IMODE(f.stat().st_mode) == 0o640, f          # 0o666 less the umask, not mkstemp's 0600
        f.chmod(0o604)
        write(f)
        assert stat.S_IMODE(f.stat().st_mode) == 0o604, f          # as open(f, "w") would leave it
    plt.close(fig)
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_json_html_and_figures_are_written_atomically(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    fig, _ = plt.subplots()
    targets = {"doc.json": lambda p: write_json(p, {"new": 1}), "report.html": lambda p: write_text(p, "<p>new</p>"),
               "fig.png": lambda p: save_figure(fig, p)}
    for name in targets:
        (tmp_path / name).write_text("old")
    _full_disk(monkeypatch)
    for name, write in targets.items():
        with pytest.raises(OSError, match="No space left"):
            write(tmp_path / name)
    monkeypatch.undo()
    plt.close(fig)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(targets)      # no temporary file left behind
    assert all((tmp_path / name).read_text() == "old" for name in targets)


def test_the_run_folders_json_and_report_are_written_atomically(tmp_path, monkeypatch):
    from test_scenario import _two_seeds

    from nqcs.report import RunFolderError, write_report
    from nqcs.scenario import run_scenario

    out = tmp_path / "o"
    run_scenario(_two_seeds(tmp_path), out)
    before = {f: (out / f).read_bytes() for f in ("report.html", "summary.json")}
    _full_disk(monkeypatch)
    with pytest.raises(RunFolderError, match="report.html: cannot write it .No space left"):
        write_report(out)
    monkeypatch.undo()
    assert {f: (out / f).read_bytes() for f in before} == before
    assert not [p for p in out.rglob("*") if p.name.endswith(".part")]


def test_json_is_standard_nan_and_infinity_are_null():
    doc = {"a": math.nan, "b": [math.inf, -math.inf, 1.5], "c": np.float64("nan"), "d": np.arange(2),
           "e": np.int64(3), "f": np.bool_(True), 2: None}
    text = dumps_json(doc)
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard {c}")) == {
        "a": None, "b": [None, None, 1.5], "c": None, "d": [0, 1], "e": 3, "f": True, "2": None}
    assert json.loads(dumps_json({"x": object()}, default=lambda o: math.nan)) == {"x": None}
