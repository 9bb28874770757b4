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


@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    out = d / "o"
    S.run_scenario(_two_seeds(d), out)
    return out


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
def test_ctrl_c_anywhere_after_the_folder_is_touched_leaves_it_saying_interrupted(where, a_run, tmp_path,
                                                                                   monkeypatch):
    import shutil

    f = _two_seeds(tmp_path)
    out = tmp_path / "o"
    shutil.copytree(a_run, out)                   # a previous run to replace

    def stop(*a, **k):
        raise KeyboardInterrupt

    if where == "clear":
        real = Path.mkdir
        monkeypatch.setattr(Path, "mkdir",
                            lambda self, *a, **k: stop() if self.name == "results" else real(self, *a, **k))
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


@pytest.mark.parametrize("damage, says", [
    (lambda o: (o / "meta.json").write_text("[1]"), "meta.json: damaged (must be a JSON object, got list)"),
    (lambda o: (o / "meta.json").write_bytes(b'{"a": "\xff"}'), "meta.json: damaged (not UTF-8 text"),
    (lambda o: (o / "meta.json").write_text('{"engines": [1]}'), "meta.json: engines = [1]: must be a list of names"),
    (lambda o: (o / "scenario.toml").write_bytes(b"name = '\xe9'"), "scenario.toml: damaged (not UTF-8 text"),
    (lambda o: (o / "summary.json").write_bytes(b"\xff\xfe"), "summary.json: damaged (not UTF-8 text"),
    (lambda o: _edit(o, lambda s: s["runs"][0].update(final_tracking_error="x")),
     "summary.json: runs[0].final_tracking_error = 'x': must be a number or null"),
    (lambda o: _edit(o, lambda s: s["runs"][1].update(status=0)), "summary.json: runs[1].status = 0: must be a string"),
    (lambda o: _edit(o, lambda s: s["runs"][0].update(seed=True)), "runs[0].seed = True: must be a whole number"),
    (lambda o: _edit(o, lambda s: s.update(scenario=None)), "summary.json: scenario = None: must be a string"),
    (lambda o: _edit(o, lambda s: s["runs"][0].pop("file")), "summary.json: runs[0].file is missing"),
    (lambda o: ((o / "report.html").unlink(), (o / "report.html").mkdir()), "report.html: is a folder"),
])
def test_report_on_a_damaged_folder_names_the_file_and_field(damage, says, a_run, tmp_path):
    import shutil

    out = tmp_path / "o"
    shutil.copytree(a_run, out)
    damage(out)
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 2 and says in r.output.replace("\n", " ") and "Traceback" not in r.output, r.output


def _edit(out, change):
    doc = json.loads((out / "summary.json").read_text())
    change(doc)
    (out / "summary.json").write_text(json.dumps(doc))


def _strict(text):
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"summary.json holds {c}: not standard JSON"))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_huge_initial_state_diverges_into_a_complete_folder_with_a_report(tmp_path):
    f = tmp_path / "huge.toml"
    f.write_text(BASE.replace("xp0 = [1.0, 0.0]", "xp0 = [1e308, 1e308]"))
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "diverged" in r.output and "the run failed" not in r.output, r.output
    s = _strict((tmp_path / "o" / "summary.json").read_text())
    assert s["complete"] is True and s["runs"][0]["status"] == "diverged"
    assert s["runs"][0]["final_tracking_error"] is None                 # NaN, written as null
    html = (tmp_path / "o" / "report.html").read_text()
    assert html.count("data:image/png") == 5
    (tmp_path / "o" / "report.html").unlink()
    r = CliRunner().invoke(app, ["report", str(tmp_path / "o")])
    assert r.exit_code == 0
    assert "final not finite (null in summary.json)" in (tmp_path / "o" / "report.html").read_text()


def test_a_failed_run_leaves_a_folder_that_says_so_and_that_report_handles(tmp_path, monkeypatch):
    import nqcs.report

    f = _two_seeds(tmp_path)
    real = sys.modules["nqcs.simulate"].simulate
    calls = []

    def second_fails(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return real(*a, **k)

    monkeypatch.setattr(sys.modules["nqcs.simulate"], "simulate", second_fails)
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "the run failed: RuntimeError: disk on fire" in r.output
    s = _strict((tmp_path / "o" / "summary.json").read_text())
    assert s["state"] == "failed" and s["seeds_done"] == [1] and s["error"] == "RuntimeError: disk on fire"
    monkeypatch.setattr(nqcs.report, "figures", lambda res: 1 / 0)      # a figure that cannot be drawn
    r = CliRunner().invoke(app, ["report", str(tmp_path / "o")])
    html = (tmp_path / "o" / "report.html").read_text()
    assert r.exit_code == 0 and "disk on fire" in html and "could not be drawn: ZeroDivisionError" in html


def test_the_report_gives_the_largest_error_after_the_start_beside_the_initial_one(a_run):
    import re

    import nqcs

    html = (a_run / "report.html").read_text()
    for seed in (1, 2):
        res = nqcs.load(a_run / "results" / f"seed_{seed}.npz")
        eta = res.tracking_error_norm()
        t0 = 0.1 * float(res.t[-1])
        late = float(eta[res.t >= t0].max())
        block = html.split(f"<h2>seed {seed}</h2>")[1]
        m = re.search(r"initial ([\d.e+-]+), final [^,]+, largest ([\d.e+-]+) \(largest after t = ([\d.e+-]+): "
                      r"([\d.e+-]+)\)", block)
        assert m, block[:400]
        assert float(m.group(1)) == pytest.approx(float(eta[0]), rel=1e-3)
        assert float(m.group(3)) == pytest.approx(t0, rel=1e-3) and float(m.group(4)) == pytest.approx(late, rel=1e-3)
        assert late < float(m.group(2))          # here the initial error is the largest: the late one says more
