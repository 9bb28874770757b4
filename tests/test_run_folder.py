"""The run folder through the CLI: redone in place, interrupted at any point, a run that fails, and `nqcs report`."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from test_scenario import BASE, _two_seeds

import nqcs.scenario as S
from nqcs.cli import app


def _state(out):
    return json.loads((out / "summary.json").read_text())


def test_a_run_redone_in_place_keeps_its_scenario_file(tmp_path):
    f = _two_seeds(tmp_path)
    out = tmp_path / "o"
    assert CliRunner().invoke(app, ["run", str(f), "--out", str(out)]).exit_code == 0
    text = (out / "scenario.toml").read_text()
    r = CliRunner().invoke(app, ["run", str(out / "scenario.toml"), "--out", str(out), "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (out / "scenario.toml").read_text() == text and _state(out)["complete"] is True
    assert sorted(p.name for p in (out / "results").iterdir()) == ["seed_1.npz", "seed_2.npz"]
    # another file of the run as the input: refused (it would be replaced), nothing touched
    (out / "report.html").write_text(text)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    r = CliRunner().invoke(app, ["run", str(out / "report.html"), "--out", str(out), "--overwrite"])
    assert r.exit_code == 2 and "is the run folder's report.html" in r.output
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("where", ["clear", "scenario.toml", "versions", "simulate"])
def test_ctrl_c_anywhere_after_the_folder_is_touched_leaves_it_saying_interrupted(where, tmp_path, monkeypatch):
    f = _two_seeds(tmp_path)
    out = tmp_path / "o"
    assert CliRunner().invoke(app, ["run", str(f), "--out", str(out)]).exit_code == 0   # a previous run to replace

    def stop(*a, **k):
        raise KeyboardInterrupt

    if where == "clear":
        real = Path.mkdir
        monkeypatch.setattr(Path, "mkdir", lambda self, *a, **k: stop() if self.name == "results" else real(self, *a, **k))
    elif where == "scenario.toml":
        import nqcs.fileio as fio
        orig = fio.write_text
        monkeypatch.setattr(fio, "write_text", lambda p, t: stop() if Path(p).name == "scenario.toml" else orig(p, t))
    elif where == "versions":
        monkeypatch.setattr(S, "_versions", stop)
    else:
        monkeypatch.setattr(sys.modules["nqcs.simulate"], "simulate", stop)
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(out), "--overwrite"])
    assert r.exit_code == 130 and "interrupted:" in r.output and "Traceback" not in r.output, r.output
    s = _state(out)
    assert s["state"] == "interrupted" and s["complete"] is False and s["seeds_done"] == []
    assert json.loads((out / "meta.json").read_text())["state"] == "interrupted"
    monkeypatch.undo()
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 0 and "incomplete run" in (out / "report.html").read_text()


def test_ctrl_c_while_reading_the_scenario_writes_nothing(tmp_path, monkeypatch):
    f = _two_seeds(tmp_path)

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(S, "parse_scenario", stop)
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "never")])
    assert r.exit_code == 130 and "interrupted before anything was written" in r.output
    assert not (tmp_path / "never").exists()


def test_sigint_to_nqcs_run_exits_130_with_a_message_and_an_interrupted_folder(tmp_path):
    f = tmp_path / "long.toml"
    f.write_text(BASE.replace("horizon = 1.0", 'horizon = 1e4\nengine = "reference"\nstore = "events"'))
    out = tmp_path / "o"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    p = subprocess.Popen([sys.executable, "-c", "from nqcs.cli import app; app()", "run", str(f), "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.time() + 60
        while time.time() < deadline and not ((out / "summary.json").is_file() and (out / "meta.json").is_file()
                                              and "versions" in json.loads((out / "meta.json").read_text())):
            time.sleep(0.05)
        time.sleep(0.3)                           # inside the simulation now
        p.send_signal(signal.SIGINT)
        output, _ = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    text = output.decode()
    assert p.returncode == 130 and "interrupted:" in text and "Traceback" not in text, text
    assert _state(out)["state"] == "interrupted"
