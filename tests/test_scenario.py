"""Scenario files: validation with paths, every example runs, the run folder reproduces the run, the CLI."""
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import nqcs
from nqcs.cli import app
from nqcs.scenario import ScenarioError, load_scenario, parse_scenario, run_scenario

# scenario files (the study files examples/study_*.toml are tested in tests/test_studies.py)
EXAMPLES = sorted(p for p in (Path(__file__).resolve().parents[1] / "examples").glob("*.toml")
                  if not p.name.startswith("study_"))

BASE = """
name = "t"
[system]
kind = "custom"
plant = { kind = "linear", A = [[0.0, 1.0], [-2.0, -1.0]], B = [[0.0], [1.0]], C = [[1.0, 0.0], [0.0, 1.0]] }
controller = { kind = "linear", D = [[-1.0, -1.0]] }
[initial]
xp0 = [1.0, 0.0]
xr0 = [0.0, 0.0]
[simulation]
horizon = 1.0
[[networks]]
name = "a"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }
nodes = [{ name = "y", signals = ["yp"] }]
[[networks]]
name = "b"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }
nodes = [{ name = "u", signals = ["uc"] }]
"""


def test_there_are_the_five_promised_examples():
    names = {p.stem for p in EXAMPLES}
    assert {"paper_fig1_rr", "paper_fig2_tod", "mixed_tt_et", "batch_reactor", "sampled_data"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_every_example_runs(path, tmp_path):
    summary = run_scenario(path, tmp_path / "run")
    assert summary["success"]
    for f in ("scenario.toml", "resolved.json", "meta.json", "summary.json", "report.html"):
        assert (tmp_path / "run" / f).is_file(), f
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["versions"]["nqcs"] == nqcs.__version__ and meta["seeds"] == [r["seed"] for r in summary["runs"]]
    for r in summary["runs"]:
        res = nqcs.load(tmp_path / "run" / r["file"])
        assert res.success and np.array_equal(res.transmissions, [n["transmissions"] for n in r["networks"]])


def test_mixed_example_has_one_time_and_one_event_triggered_network(tmp_path):
    s = run_scenario([p for p in EXAMPLES if p.stem == "mixed_tt_et"][0], tmp_path)["runs"][0]["networks"]
    assert s[0]["transmissions"] == s[0]["samples"] and s[1]["transmissions"] < s[1]["samples"]


def test_the_run_folder_alone_reproduces_the_run(tmp_path):
    src = [p for p in EXAMPLES if p.stem == "batch_reactor"][0]
    run_scenario(src, tmp_path / "one")
    run_scenario(tmp_path / "one" / "scenario.toml", tmp_path / "two")
    for seed in (0, 1, 2):
        a = nqcs.load(tmp_path / "one" / "results" / f"seed_{seed}.npz")
        b = nqcs.load(tmp_path / "two" / "results" / f"seed_{seed}.npz")
        assert a == b
    resolved = json.loads((tmp_path / "one" / "resolved.json").read_text())
    assert resolved["networks"][0]["timing"]["interval_min"] == 0.005 and resolved["simulation"]["max_step"] == 1e-3


def _errors(text):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "s.toml")
    return ei.value.errors


@pytest.mark.parametrize("change, expected", [
    (("interval_max = 0.05, delay_max = 0.01 }\nnodes = [{ name = \"u\"", "interval_max = 0.01, delay_max = 0.02 }\n"
      "nodes = [{ name = \"u\""),
     "networks[1].timing.delay_max = 0.02: must not exceed interval_max = 0.01"),
    (("horizon = 1.0", "horizon = -1.0"), "simulation.horizon = -1.0: input should be greater than 0"),
    (("horizon = 1.0", "horizn = 1.0"), "simulation.horizn: unknown key 'horizn'; did you mean 'horizon'?"),
    (("horizon = 1.0", "horizon = 1.0\nmethod = \"euler\""), "simulation.method = 'euler': input should be 'rk4', "
                                                                "'rk45' or 'dop853'"),
    (("horizon = 1.0", "horizon = 1.0\nmax_step = inf"), "simulation.max_step: max_step=inf must be positive and finite"),
    (("horizon = 1.0", "horizon = 1.0\nmethod = \"rk45\"\nrtol = 0.0"), "simulation.rtol = 0.0: input should be "
                                                                          "greater than 0"),
    (("name = \"y\", signals", "name = \"y\", sigals"), "networks[0].nodes[0].sigals: unknown key 'sigals'; did "
                                                       "you mean 'signals'?"),
    (("law = \"constant\", interval_max = 0.05, delay_max = 0.01 }\nnodes = [{ name = \"y\"",
      "law = \"uniform\", interval_max = 0.05, delay_max = 0.01 }\nnodes = [{ name = \"y\""),
     "networks[0].timing.interval_min: required by law = 'uniform'"),
    (("xp0 = [1.0, 0.0]", "xp0 = [1.0]"), "initial.xp0 = [1.0]: has length 1, expected 2"),
    (("signals = [\"uc\"]", "signals = [\"yp[1]\"]"),
     "networks[1].nodes[0].signals: network 'b', node 'u': signal 'yp[1]' is already carried by network 'a'"),
    (("kind = \"custom\"", "kind = \"spaceship\""), "system: kind='spaceship' is not one of"),
    (("D = [[-1.0, -1.0]]", "D = [[-1.0, -1.0, 3.0]]"), "system.controller.D: has 3 columns, expected 2"),
    (("timing = { law = \"constant\", interval_max = 0.05, delay_max = 0.01 }\nnodes = [{ name = \"u\"",
      "timing = { law = \"constant\", interval_max = 0.05, delay_max = 0.01 }\ntrigger = { kind = \"paper-etm\", "
      "gamma = 1.0, rho = 0.1, lambda_bar = 1.5 }\nnodes = [{ name = \"u\""),
     "networks[1].trigger.lambda_bar = 1.5: input should be less than 1"),
])
def test_errors_name_the_path_the_value_and_the_rule(change, expected):
    old, new = change
    assert old in BASE, old
    errs = _errors(BASE.replace(old, new))
    assert any(expected in e for e in errs), errs


def test_python_callables_by_module_and_name(tmp_path):
    text = BASE.replace(
        'plant = { kind = "linear", A = [[0.0, 1.0], [-2.0, -1.0]], B = [[0.0], [1.0]], C = [[1.0, 0.0], [0.0, 1.0]] }',
        'plant = { kind = "python", dynamics = "test_fast:pendulum", output = "test_fast:first_state", '
        'n_states = 2, n_inputs = 1, n_outputs = 1, params = { g = 9.81, d = 0.5 } }').replace(
        'D = [[-1.0, -1.0]]', 'D = [[-3.0]]').replace('signals = ["yp"]', 'signals = ["yp", "yr"]')
    sc, system = parse_scenario(text)
    assert system.plant.dynamics.__name__ == "pendulum"
    res = nqcs.simulate(system, 1.0, xp0=sc.initial.xp0, xr0=sc.initial.xr0)
    assert res.success and res.meta["engine"] == "fast"
    errs = _errors(text.replace("test_fast:pendulum", "test_fast:no_such_function"))
    assert "system.plant.dynamics = 'test_fast:no_such_function': cannot import it" in errs[0]


def test_cli_exit_codes_and_nothing_written_when_invalid(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("horizon = 1.0", "horizon = 0"))
    r = CliRunner().invoke(app, ["run", str(bad), "--out", str(tmp_path / "never")])
    assert r.exit_code == 2 and "simulation.horizon = 0" in r.output
    assert not (tmp_path / "never").exists()
    assert CliRunner().invoke(app, ["validate", str(bad)]).exit_code == 2
    assert CliRunner().invoke(app, ["validate", str(tmp_path / "missing.toml")]).exit_code == 2
    good = tmp_path / "good.toml"
    good.write_text(BASE)
    assert CliRunner().invoke(app, ["validate", str(good)]).exit_code == 0
    r = CliRunner().invoke(app, ["run", str(good), "--out", str(tmp_path / "ok")])
    assert r.exit_code == 0, r.output
    assert "samples" in r.output and (tmp_path / "ok" / "report.html").is_file()
    (tmp_path / "ok" / "report.html").unlink()
    assert CliRunner().invoke(app, ["report", str(tmp_path / "ok")]).exit_code == 0
    assert (tmp_path / "ok" / "report.html").is_file()
    assert CliRunner().invoke(app, ["report", str(tmp_path)]).exit_code == 2
    unstable = tmp_path / "unstable.toml"
    unstable.write_text(BASE.replace("[-2.0, -1.0]]", "[10.0, 0.0]]").replace("D = [[-1.0, -1.0]]", "D = [[0.0, 0.0]]")
                        .replace("horizon = 1.0", "horizon = 30.0\nmax_norm = 1000.0"))
    r = CliRunner().invoke(app, ["run", str(unstable), "--out", str(tmp_path / "div")])
    assert r.exit_code == 1 and "diverged" in r.output


@pytest.mark.parametrize("cmd", ["run", "validate", "report", "design", "reproduce"])
def test_every_command_help_shows_an_example(cmd):
    r = CliRunner().invoke(app, [cmd, "--help"])
    assert r.exit_code == 0 and "Example" in r.output and f"nqcs {cmd}" in r.output


def test_statespace_interop():
    control = pytest.importorskip("control")
    P = control.ss([[0, 1], [-2, -1]], [[0], [1]], np.eye(2), np.zeros((2, 1)))
    K = control.ss([], [], [], [[-1, -1, 1, 1]])
    net = nqcs.Network("n", [nqcs.Node("y", ["yp"])], T=0.05, Delta=0.01)
    sysm = nqcs.NetworkedSystem(plant=P, controller=K, networks=[net])
    res = nqcs.simulate(sysm, 2.0, xp0=[1, 0], xr0=[0, 0])
    ref = nqcs.simulate(nqcs.NetworkedSystem(plant=nqcs.System.linear([[0, 1], [-2, -1]], [[0], [1]], np.eye(2)),
                                             controller=nqcs.System.static_gain([[-1, -1, 1, 1]]), networks=[net]),
                        2.0, xp0=[1, 0], xr0=[0, 0])
    assert np.array_equal(res.x_p, ref.x_p)
    tr = res.to_timeresponse()
    assert isinstance(tr, control.TimeResponseData)
    assert tr.outputs.shape == (2, res.t.size) and np.array_equal(tr.time, res.t)
    assert np.array_equal(tr.states, res.x_p.T)
    with pytest.raises(ValueError, match="continuous-time"):
        nqcs.System.from_statespace(control.ss(P.A, P.B, P.C, P.D, dt=0.1))


FIG1 = (Path(__file__).resolve().parents[1] / "examples" / "paper_fig1_rr.toml").read_text()


def test_a_weighted_w_in_a_scenario_validates_and_runs(tmp_path):
    text = FIG1.replace('trigger = { kind = "robot-arms-etm", rho_fraction = 0.5 }',
                        'trigger = { kind = "paper-etm", gamma = 2.0, rho = 0.02, lambda_bar = 0.9, '
                        'W = { kind = "weighted", omega = 0.25, channels = ["eta", "c"] } }', 1)
    text = text.replace("horizon = 23.0", "horizon = 0.3")
    _, sysm = parse_scenario(text, "w.toml")
    assert sysm.networks[0].trigger.W == nqcs.WeightedW(0.25, ("eta", "c"))
    f = tmp_path / "w.toml"
    f.write_text(text)
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    bad = text.replace("omega = 0.25, channels", "omega = 0.7, channels")
    with pytest.raises(ScenarioError, match=r"trigger.W.omega = 0.7 must lie in"):
        parse_scenario(bad, "w.toml")


def test_robot_arms_etm_constants_follow_the_arm_not_the_position():
    a, b = FIG1.index("[[networks]]"), FIG1.rindex("[[networks]]")
    swapped = FIG1[:a] + FIG1[b:].rstrip() + "\n\n" + FIG1[a:b]
    _, s0 = parse_scenario(FIG1, "fig1.toml")
    _, s1 = parse_scenario(swapped, "swapped.toml")
    g0 = {n.name: (n.trigger.gamma, n.trigger.rho) for n in s0.networks}
    g1 = {n.name: (n.trigger.gamma, n.trigger.rho) for n in s1.networks}
    assert [n.name for n in s1.networks] == ["arm2", "arm1"] and g0 == g1 and g0["arm1"] != g0["arm2"]
    mixed = FIG1.replace('signals = ["uc.u1", "uf.u1"]', 'signals = ["uc.u2", "uf.u1"]', 1) \
                .replace('signals = ["uc.u2", "uf.u2"]', 'signals = ["uc.u1", "uf.u2"]', 1)
    with pytest.raises(ScenarioError, match=r"networks\[0\].trigger.kind = 'robot-arms-etm': .* carries signals of "
                                            r"arm\(s\) \[1, 2\]"):
        parse_scenario(mixed, "mixed.toml")


def test_robot_arms_etm_constants_follow_the_networks_own_node_count():
    """lambda_i = max{sqrt((ell_i - 1)/ell_i), omega n + Omega} (Section V) with the network's own ell_i."""
    from nqcs.examples import robot_arms as ra

    two = FIG1.replace('{ name = "q11", signals = ["yp.q11", "yr.q11"]', '{ name = "q1", signals = ["yp.q11", '
                       '"yr.q11", "yp.q12", "yr.q12"]', 1)
    two = re.sub(r'\n  \{ name = "q12", signals = \["yp.q12", "yr.q12"\][^\n]*', "", two, count=1)
    _, s = parse_scenario(two, "two.toml")
    arm1, arm2 = s.networks
    assert (len(arm1.nodes), len(arm2.nodes)) == (2, 3)
    # ell = 2: sqrt(1/2) < omega n + Omega = 0.25 * 0.8 + 0.6 = 0.8; ell = 3: sqrt(2/3) = 0.8165 > 0.8
    assert arm1.trigger.lambda_bar == pytest.approx(0.8, abs=1e-12)
    assert arm2.trigger.lambda_bar == pytest.approx(math.sqrt(2.0 / 3.0), abs=1e-12)
    k = {ell: ra.arm_constants("rr", 0, ell=ell) for ell in (1, 3, 4)}
    assert (k[1]["lambda_floor"], k[1]["M"]) == (0.0, 1.0) and k[3]["M"] == pytest.approx(math.sqrt(3.0))
    assert k[4]["lambda"] == pytest.approx(math.sqrt(0.75)) and k[4]["L0"] == pytest.approx(2 * k[4]["D"])
    with pytest.raises(ValueError, match="ell=0: the number of nodes of an arm's network must be a positive"):
        ra.arm_constants("tod", 0, ell=0)


def test_robot_arms_etm_refuses_an_arm_split_across_networks():
    split = FIG1.replace('  { name = "u1", signals = ["uc.u1", "uf.u1"]', '  # u1 moved', 1) + """
[[networks]]
name = "arm1u"
protocol = "round-robin"
timing = { law = "constant", interval_max = 0.01, delay_max = 0.0015 }
trigger = { kind = "time" }
nodes = [{ name = "u1", signals = ["uc.u1", "uf.u1"] }]
"""
    with pytest.raises(ScenarioError, match=r"networks\[0\].trigger.kind = 'robot-arms-etm': network 'arm1' carries "
                                            r"arm 1, but network 'arm1u' carries signals of arm 1 too"):
        parse_scenario(split, "split.toml")


def test_robot_arms_etm_omega_is_checked_against_the_networks_own_quantizers():
    ok = FIG1.replace("omega = 0.6 }", "omega = 0.9 }")       # zoom Omega 0.9: interval (0, 0.125)
    _, s = parse_scenario(ok, "ok.toml")
    assert s.networks[0].trigger.W.omega == pytest.approx(0.0625)
    with pytest.raises(ScenarioError, match=r"networks\[0\].trigger.omega: omega=0.2 must lie in .* = \(0, 0.125"):
        parse_scenario(ok.replace("rho_fraction = 0.5 }", "rho_fraction = 0.5, omega = 0.2 }", 1), "bad.toml")
    with pytest.raises(ScenarioError, match=r"networks\[0\].trigger.omega = 0.4: omega weighs the errors of the "
                                            "example-text W only"):
        parse_scenario(FIG1.replace("rho_fraction = 0.5 }", 'rho_fraction = 0.5, W = "eq-33", omega = 0.4 }', 1),
                       "eq33.toml")
    _, s = parse_scenario(FIG1.replace("rho_fraction = 0.5 }", 'rho_fraction = 0.5, W = "eq-33" }'), "eq33.toml")
    assert all(isinstance(n.trigger.W, nqcs.NormW) for n in s.networks)


def test_a_delay_equal_to_the_interval_validates_and_runs(tmp_path):
    text = BASE.replace("interval_max = 0.05, delay_max = 0.01", "interval_max = 0.05, delay_max = 0.05")
    f = tmp_path / "d.toml"
    f.write_text(text)
    assert CliRunner().invoke(app, ["validate", str(f)]).exit_code == 0
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["runs"][0]["networks"][0]["samples"] == 20


@pytest.mark.parametrize("old, new, path", [
    ("seeds = [0]", "seeds = [-1]", r"simulation.seeds\[0\] = -1: input should be greater than or equal to 0"),
    ("seeds = [0]", "seeds = [1, 1]", r"simulation.seeds: seed\(s\) \[1\] given more than once"),
    ("seeds = [0]", "seeds = [true]", r"simulation.seeds\[0\] = True: input should be a valid integer"),
    ("horizon = 8.0", 'horizon = "8"', r"simulation.horizon = '8': .* must be a number"),
    ("horizon = 8.0", "horizon = 8.0\nmax_step = 0.0", r"simulation.max_step = 0.0"),
    ("horizon = 8.0", "horizon = inf", r"simulation.horizon: horizon=inf must be positive and finite"),
    ("horizon = 8.0", "horizon = 8.0\nmax_step = inf", r"simulation.max_step: max_step=inf must be positive"),
    ("xp0 = [1.0, 0.0]", "xp0 = [nan, 0.0]", r"initial.xp0\[0\] = nan: must be finite"),
    ("interval_max = 0.05, delay_max = 0.01", "interval_max = 1e-300, delay_max = 0.0",
     r"simulation: a run needs about .* GiB"),
])
def test_validate_refuses_what_run_could_not_run(old, new, path, tmp_path):
    text = (Path(__file__).resolve().parents[1] / "examples" / "sampled_data.toml").read_text()
    assert old in text
    f = tmp_path / "bad.toml"
    f.write_text(text.replace(old, new, 1))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 2 and re.search(path, r.output.replace("\n", " ")), r.output
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(out)])
    assert r.exit_code == 2 and not out.exists()                  # invalid input: nothing written


def test_a_huge_store_step_runs_like_events(tmp_path):
    text = (Path(__file__).resolve().parents[1] / "examples" / "sampled_data.toml").read_text()
    f = tmp_path / "s.toml"
    f.write_text(text.replace('store = "full"', "store = 1000000000000000000000").replace("horizon = 8.0",
                                                                                         "horizon = 0.5"))
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output


def test_a_file_that_is_not_utf8_is_an_invalid_scenario(tmp_path):
    f = tmp_path / "x.toml"
    f.write_bytes(bytes(range(128, 256)) * 2)
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 2 and "not a text file in UTF-8" in r.output


def _two_seeds(tmp_path, name="two"):
    text = BASE.replace('name = "t"', f'name = "{name}"').replace("horizon = 1.0", "horizon = 0.3\nseeds = [1, 2]")
    f = tmp_path / "two.toml"
    f.write_text(text)
    return f


def test_output_folders_are_checked_before_anything_runs(tmp_path, monkeypatch):
    f = _two_seeds(tmp_path)
    afile = tmp_path / "afile"
    afile.write_text("x")
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(afile)])
    assert r.exit_code == 2 and "is a file, not a folder" in r.output
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(afile / "sub")])
    assert r.exit_code == 2 and "cannot write there" in r.output
    out = tmp_path / "o"
    assert CliRunner().invoke(app, ["run", str(f), "--out", str(out)]).exit_code == 0
    (out / "results" / "seed_99.npz").write_bytes(b"stale")
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(out)])
    assert r.exit_code == 2 and "not empty" in r.output and "--overwrite" in r.output
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(out), "--overwrite"])
    assert r.exit_code == 0 and not (out / "results" / "seed_99.npz").exists()
    assert sorted(p.name for p in (out / "results").iterdir()) == ["seed_1.npz", "seed_2.npz"]
    # the scenario's name cannot steer the default folder
    monkeypatch.chdir(tmp_path)
    esc = _two_seeds(tmp_path, name="../../escape")
    assert CliRunner().invoke(app, ["run", str(esc)]).exit_code == 0
    assert (tmp_path / "out" / "escape" / "summary.json").is_file()


def test_an_interrupted_run_leaves_a_folder_that_says_so(tmp_path):
    f = _two_seeds(tmp_path)
    out = tmp_path / "o"

    def stop(k, t):
        if k == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_scenario(f, out, progress=stop)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["state"] == "interrupted" and summary["seeds_done"] == [1]
    assert json.loads((out / "meta.json").read_text())["state"] == "interrupted"
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 0 and "incomplete run" in (out / "report.html").read_text()


def test_report_on_a_damaged_folder_is_a_clear_error(tmp_path):
    f = _two_seeds(tmp_path)
    out = tmp_path / "o"
    run_scenario(f, out)
    (out / "summary.json").write_text("{not json")
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 2 and "summary.json: damaged" in r.output
    run_scenario(f, out, overwrite=True)
    (out / "results" / "seed_2.npz").write_bytes(b"garbage")
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 2 and "seed 2" in r.output and "not a readable nqcs result" in r.output.replace("\n", " ")


PEND_MODEL = '''
import numpy as np
def f(t, x, u, p):
    return np.array([x[1], -p["g"] * np.sin(x[0]) - x[1] + u[0]])
def h(t, x, u, p):
    return x.copy()
'''

PEND = """
name = "pendulum"
[system]
kind = "custom"
plant = { kind = "python", dynamics = "MOD:f", output = "MOD:h", n_states = 2, n_inputs = 1, n_outputs = 2, params = { g = 9.81 }, state_names = ["angle", "rate"], input_names = ["torque"], output_names = ["angle", "rate"] }
controller = { kind = "linear", D = [[-4.0, -2.0]], output_names = ["torque"] }
[initial]
xp0 = [0.5, 0.0]
xr0 = [0.0, 0.0]
[simulation]
horizon = 0.5
engine = "reference"
[[networks]]
name = "bus"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }
nodes = [{ name = "y", signals = ["yp.angle", "yr.angle", "yp.rate", "yr.rate"] }, { name = "u", signals = ["uc.torque"] }]
"""


def test_python_pieces_are_imported_next_to_the_scenario_and_everything_can_be_named(tmp_path, monkeypatch):
    (tmp_path / "pend_model_nqcs_test.py").write_text(PEND_MODEL)
    f = tmp_path / "pend.toml"
    f.write_text(PEND.replace("MOD", "pend_model_nqcs_test"))
    monkeypatch.chdir("/")                                          # not the scenario's folder
    sc, sysm = load_scenario(f)
    assert sysm.plant.state_names == ("angle", "rate") and sysm.plant.input_names == ("torque",)
    assert sysm.controller.output_names == ("torque",) and sysm.layouts[0].signals[-1] == "uc[0]"
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    res = nqcs.load(tmp_path / "out" / "results" / "seed_0.npz")
    assert res.meta["state_labels"]["x_p"] == ["angle", "rate"] and "zhat.uc.torque" in res.to_frame()
    f.write_text(PEND.replace("MOD", "no_such_module_nqcs"))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 2 and "looked next to the scenario" in r.output


def test_problems_of_several_networks_are_reported_in_one_pass():
    two = BASE.replace('name = "b"', 'name = "a"')
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(two, "dup.toml")
    assert ei.value.errors == ["networks[1].name = 'a': already the name of networks[0]"]
    bad = FIG1.replace("omega = 0.6 }", "omega = 0.95 }")            # both arms: omega 0.25 outside (0, 0.0625)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(bad.replace("rho_fraction = 0.5 }", "rho_fraction = 0.5, omega = 0.25 }"), "two.toml")
    assert [e.split(":")[0] for e in ei.value.errors] == ["networks[0].trigger.omega", "networks[1].trigger.omega"]


def test_the_engine_its_fallback_reason_and_the_compile_time_are_recorded(tmp_path):
    f = _two_seeds(tmp_path)
    run_scenario(f, tmp_path / "o")
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    info = summary["runs"][0]["engine_info"]
    assert info["engine"] in ("fast", "reference") and info["compile_s"] >= 0
    assert json.loads((tmp_path / "o" / "meta.json").read_text())["engine_info"]["1"] == info
    assert "compile time" in (tmp_path / "o" / "report.html").read_text()
    text = f.read_text().replace("horizon = 0.3", 'horizon = 0.3\nengine = "reference"')
    f.write_text(text)
    run_scenario(f, tmp_path / "o", overwrite=True)
    info = json.loads((tmp_path / "o" / "summary.json").read_text())["runs"][0]["engine_info"]
    assert info == {"engine": "reference", "fallback_reason": None, "kernel_compiled_now": False, "compile_s": 0.0}


def test_timing_network_and_option_problems_come_in_one_pass():
    text = (BASE.replace("interval_max = 0.05, delay_max = 0.01 }", "interval_max = 0.05, delay_max = 0.09 }", 1)
                .replace("horizon = 1.0", "horizon = inf"))
    text = text.replace('nodes = [{ name = "u", signals = ["uc"] }]',
                        'nodes = [{ name = "u", signals = ["uc"] }, { name = "u", signals = ["uf"] }]')
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "waves.toml")
    paths = [e.split(":")[0].split(" =")[0] for e in ei.value.errors]
    assert paths == ["networks[0].timing.delay_max", "networks[1]", "simulation.horizon"], ei.value.errors


@pytest.mark.parametrize("old, new, path", [
    ('timing = { law = "constant", interval_max = 0.05, delay_max = 0.01 }',
     'timing = { law = "trace", interval_max = 0.05, delay_max = 0.01, intervals = [0.01] }',
     r"networks\[0\].timing.intervals: the trace ends at t = 0.01, before horizon = 1.0"),
    ('controller = { kind = "linear", D = [[-1.0, -1.0]] }', 'controller = { kind = "linear", D = [[nan, -1.0]] }',
     r"system.controller: system 'controller': K\[0, 0\]=nan must be finite"),
])
def test_more_of_what_run_could_not_run_is_refused_by_validate(old, new, path, tmp_path):
    assert old in BASE
    f = tmp_path / "bad.toml"
    f.write_text(BASE.replace(old, new, 1))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 2 and re.search(path, r.output), r.output


def test_robot_arm_constants_must_be_positive_and_finite():
    with pytest.raises(ScenarioError, match=r"system.robot-arms.c.0 = 0.0|system.*c.*greater than 0"):
        parse_scenario(FIG1.replace('kind = "robot-arms"', 'kind = "robot-arms"\nc = [0.0, 4.0]'), "c.toml")


def test_a_run_that_fails_is_a_message_exit_1_and_a_folder_that_says_failed(tmp_path):
    (tmp_path / "boom_model_nqcs.py").write_text(PEND_MODEL.replace('return x.copy()', 'if t > 0.2:\n        raise '
                                                                    'RuntimeError("sensor lost")\n    return x.copy()'))
    f = tmp_path / "boom.toml"
    f.write_text(PEND.replace("MOD", "boom_model_nqcs"))
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "out")])
    assert r.exit_code == 1 and "the run failed: RuntimeError: sensor lost" in r.output
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["state"] == "failed"


def test_report_refuses_result_files_outside_the_folder(tmp_path):
    f = _two_seeds(tmp_path)
    out = tmp_path / "o"
    run_scenario(f, out)
    doc = json.loads((out / "summary.json").read_text())
    doc["runs"][0]["file"] = "../../../etc/passwd"
    (out / "summary.json").write_text(json.dumps(doc))
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 2 and "lies outside the run folder" in r.output
    (out / "results" / "seed_1.npz").unlink()
    (out / "results" / "seed_1.npz").mkdir()
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(out), "--overwrite"])
    assert r.exit_code == 2 and "is a folder where the run writes a file" in r.output


def test_schema_errors_do_not_hide_the_cross_field_problems_of_other_sections():
    text = (BASE.replace("horizon = 1.0", "horizon = -1.0")
                .replace("interval_max = 0.05, delay_max = 0.01 }", "interval_max = 0.05, delay_max = 0.09 }", 1)
                .replace("xp0 = [1.0, 0.0]", "xp0 = [1.0, 0.0, 3.0]"))
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "waves.toml")
    paths = [e.split(" =")[0].split(":")[0] for e in ei.value.errors]
    assert paths == ["simulation.horizon", "networks[0].timing.delay_max", "initial.xp0"], ei.value.errors


def test_a_huge_array_is_named_not_printed_and_empty_names_are_refused():
    big = "[" + ", ".join(["1.0"] * 200000) + "]"
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(BASE.replace("horizon = 1.0", f"horizon = {big}"), "big.toml")
    assert max(len(e) for e in ei.value.errors) < 400 and "characters)" in ei.value.errors[0]
    with pytest.raises(ValueError, match=r"state_names\[1\] is empty"):
        nqcs.System.linear([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), state_names=["a", " "])


WAVES = """
name = "waves"
[system]
kind = "custom"
plant = { kind = "linear", A = [[0.0, 1.0], [-4.0, -0.2]], B = [[0.0], [1.0]], C = [[1.0, 0.0], [0.0, 1.0]] }
controller = { kind = "linear", D = [[-6.0, -3.0, 1.0]], input = "error" }
[initial]
xp0 = [1.0, 0.0, 3.0]
xr0 = [0.0, 0.0]
[simulation]
horizon = -1.0
max_step = inf
seeds = [-1, 0]
colour = "red"
[[networks]]
name = "loop"
timing = { law = "constant", interval_max = 0.05, delay_max = 0.09 }
nodes = [ { name = "all", signals = ["yp", "yr", "ucc"] } ]
[[networks]]
name = "loop"
timing = { law = "uniform", interval_max = 0.05 }
tau0 = 1.0
nodes = [ { name = "x", signals = ["uf"], quantizer = { kind = "uniform", error_bound = -1 } } ]
"""


def test_every_problem_whose_check_does_not_depend_on_another_comes_in_one_pass():
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(WAVES, "waves.toml")
    paths = [e.split(":")[0].split(" =")[0] for e in ei.value.errors]
    assert paths == ["networks[1].nodes[0].quantizer.error_bound", "simulation.horizon", "simulation.seeds[0]",
                     "simulation.colour", "networks[0].timing.delay_max", "networks[1].timing.interval_min",
                     "networks[1].tau0", "networks[1].name", "system.controller.D", "networks[0].nodes[0].signals",
                     "initial.xp0", "simulation.max_step"], ei.value.errors
    # a plant that cannot be built hides only what depends on it (the state's length, the signals' names)
    text = WAVES.replace("A = [[0.0, 1.0], [-4.0, -0.2]]", "A = [[0.0, 1.0]]")
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "waves.toml")
    paths = [e.split(":")[0].split(" =")[0] for e in ei.value.errors]
    assert "system.plant" in paths and "initial.xp0" not in paths and "networks[1].tau0" in paths
    # every bad signal at once, the partition too, with the rest of the file valid
    text = BASE.replace('signals = ["yp"]', 'signals = ["yp", "yq", "uc[7]"]').replace('signals = ["uc"]',
                                                                                          'signals = ["yp[0]", "uc"]')
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, "sig.toml")
    assert [e.split(":")[0] for e in ei.value.errors] == ["networks[0].nodes[0].signals"] * 2 + [
        "networks[1].nodes[0].signals"], ei.value.errors


def test_sibling_modules_of_the_same_name_in_two_folders_are_each_their_own(tmp_path):
    systems = []
    for folder, gain in (("one", "1.0"), ("two", "2.0")):
        d = tmp_path / folder
        d.mkdir()
        (d / "model_nqcs_same.py").write_text(PEND_MODEL.replace("+ u[0]", f"+ {gain} * u[0]"))
        (d / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_same"))
        systems.append(load_scenario(d / "s.toml")[1])
    f1, f2 = (s.plant.dynamics for s in systems)
    assert f1 is not f2 and f1.__module__ != f2.__module__
    x, u = np.zeros(2), np.ones(1)
    assert f1(0.0, x, u, {"g": 9.81})[1] == 1.0 and f2(0.0, x, u, {"g": 9.81})[1] == 2.0
    assert load_scenario(tmp_path / "one" / "s.toml")[1].plant.dynamics is f1          # loaded once per file
    (tmp_path / "one" / "broken_nqcs.py").write_text("raise RuntimeError('no licence')\n")
    (tmp_path / "one" / "b.toml").write_text(PEND.replace("MOD", "broken_nqcs"))
    with pytest.raises(ScenarioError, match=r"cannot import it \(RuntimeError: no licence\)"):
        load_scenario(tmp_path / "one" / "b.toml")


def test_a_scenario_chooses_the_integration_method_and_its_tolerances(tmp_path):
    """``[simulation] method/rtol/atol`` reach the run exactly as the same arguments of nqcs.simulate do."""
    text = BASE.replace("horizon = 1.0", 'horizon = 1.0\nmethod = "rk45"\nrtol = 1e-7\natol = 1e-9')
    f = tmp_path / "s.toml"
    f.write_text(text)
    sc, sysm = parse_scenario(text, "s.toml")
    assert (sc.simulation.method, sc.simulation.rtol, sc.simulation.max_step) == ("rk45", 1e-7, None)
    summary = run_scenario(f, tmp_path / "run")
    saved = nqcs.load(tmp_path / "run" / summary["runs"][0]["file"])
    assert saved.meta["method"] == "rk45" and saved.meta["rtol"] == 1e-7 and saved.meta["max_step"] == math.inf
    direct = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=0, method="rk45", rtol=1e-7, atol=1e-9)
    assert np.array_equal(saved.x_p[-1], direct.x_p[-1])
    rk4 = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=0)
    assert not np.array_equal(saved.x_p[-1], rk4.x_p[-1])          # the option was not ignored


def test_a_run_folder_holds_the_scenarios_own_modules_and_runs_again_from_them_alone(tmp_path):
    """The module a scenario imports from its folder is copied into the run folder (and its hash recorded in
    meta.json): the folder's scenario.toml runs again, elsewhere, after the original folder is gone."""
    import shutil

    src = tmp_path / "src"
    src.mkdir()
    (src / "model_nqcs_copied.py").write_text(PEND_MODEL)
    (src / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_copied"))
    run_scenario(src / "s.toml", tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    mods = {m["ref"]: m for m in meta["modules"]}
    assert set(mods) == {"model_nqcs_copied:f", "model_nqcs_copied:h"}, mods
    assert all(m["sibling"] == "model_nqcs_copied.py" and len(m["sha256"]) == 64 for m in mods.values())
    assert (tmp_path / "run" / "model_nqcs_copied.py").read_text() == PEND_MODEL
    moved = tmp_path / "elsewhere"
    shutil.copytree(tmp_path / "run", moved / "run")
    shutil.rmtree(src)
    first = nqcs.load(tmp_path / "run" / "results" / "seed_0.npz")
    r = CliRunner().invoke(app, ["run", str(moved / "run" / "scenario.toml"), "--out", str(moved / "again")])
    assert r.exit_code == 0, r.output
    again = nqcs.load(moved / "again" / "results" / "seed_0.npz")
    assert np.array_equal(first.x_p, again.x_p)
    # redone in place: the folder's own module is its source, left as it is
    r = CliRunner().invoke(app, ["run", str(moved / "run" / "scenario.toml"), "--out", str(moved / "run"),
                                 "--overwrite"])
    assert r.exit_code == 0, r.output
    assert (moved / "run" / "model_nqcs_copied.py").read_text() == PEND_MODEL


def test_a_package_next_to_the_scenario_is_copied_without_its_caches(tmp_path):
    src = tmp_path / "src"
    (src / "pkg_nqcs_copied" / "__pycache__").mkdir(parents=True)
    (src / "pkg_nqcs_copied" / "__init__.py").write_text("")
    (src / "pkg_nqcs_copied" / "dyn.py").write_text(PEND_MODEL)
    (src / "pkg_nqcs_copied" / "__pycache__" / "junk.pyc").write_bytes(b"x")
    (src / "s.toml").write_text(PEND.replace("MOD", "pkg_nqcs_copied.dyn"))
    run_scenario(src / "s.toml", tmp_path / "run")
    got = tmp_path / "run" / "pkg_nqcs_copied"
    assert (got / "dyn.py").read_text() == PEND_MODEL and not (got / "__pycache__").exists()
    assert not list((tmp_path / "run").glob(".*.part"))


def test_a_module_that_the_scenarios_module_imports_from_its_folder_is_copied_too(tmp_path):
    import shutil

    src = tmp_path / "src"
    src.mkdir()
    (src / "consts_nqcs_copied.py").write_text("DAMP = 1.0\n")
    (src / "model_nqcs_copied2.py").write_text(
        PEND_MODEL.replace("import numpy as np", "import numpy as np\nfrom consts_nqcs_copied import DAMP")
                  .replace("- x[1] + u[0]", "- DAMP * x[1] + u[0]"))
    (src / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_copied2"))
    run_scenario(src / "s.toml", tmp_path / "run")
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    extra = [m for m in meta["modules"] if m["ref"] is None]
    assert [m["sibling"] for m in extra] == ["consts_nqcs_copied.py"] and len(extra[0]["sha256"]) == 64
    assert (tmp_path / "run" / "consts_nqcs_copied.py").read_text() == "DAMP = 1.0\n"
    assert not (tmp_path / "run" / "s.toml").exists()
    shutil.move(str(src), str(tmp_path / "gone"))
    import sys
    sys.modules.pop("consts_nqcs_copied", None)
    r = CliRunner().invoke(app, ["run", str(tmp_path / "run" / "scenario.toml"), "--out", str(tmp_path / "again")])
    assert r.exit_code == 0, r.output


def test_a_packages_hash_covers_the_submodule_that_defines_the_function(tmp_path):
    from nqcs.scenario import scenario_modules

    src = tmp_path / "src"
    (src / "pkg_nqcs_hashed").mkdir(parents=True)
    (src / "pkg_nqcs_hashed" / "__init__.py").write_text("")
    (src / "pkg_nqcs_hashed" / "dyn.py").write_text(PEND_MODEL)
    (src / "s.toml").write_text(PEND.replace("MOD", "pkg_nqcs_hashed.dyn"))
    sc = load_scenario(src / "s.toml")[0]
    first = scenario_modules(sc, src)
    assert {m["file"] for m in first if m["ref"]} == {str(src / "pkg_nqcs_hashed" / "dyn.py")}
    (src / "pkg_nqcs_hashed" / "dyn.py").write_text(PEND_MODEL + "\n# edited\n")
    assert {m["sha256"] for m in scenario_modules(sc, src)}.isdisjoint({m["sha256"] for m in first})


def test_validate_names_a_system_only_where_it_has_a_name_of_its_own(tmp_path):
    (tmp_path / "model_nqcs_named.py").write_text(PEND_MODEL)
    (tmp_path / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_named"))
    r = CliRunner().invoke(app, ["validate", str(tmp_path / "s.toml")])
    assert r.exit_code == 0 and "plant: 2 states; controller: 0 states" in r.output and "plant plant" not in r.output, \
        r.output


def test_nqcs_run_says_how_long_the_announced_compile_took(tmp_path):
    (tmp_path / "model_nqcs_timed.py").write_text(PEND_MODEL.replace("- x[1]", "- 0.75 * x[1]"))
    (tmp_path / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_timed").replace('engine = "reference"',
                                                                                      'engine = "fast"'))
    r = CliRunner().invoke(app, ["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "a")])
    assert r.exit_code == 0 and re.search(r"compiled the kernels of this model in [0-9.]+ s", r.output), r.output
    r = CliRunner().invoke(app, ["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "b")])
    assert r.exit_code == 0 and "compiled the kernels" not in r.output, r.output


def test_two_scenario_folders_with_a_helper_module_of_one_name_each_get_their_own(tmp_path):
    """A/model.py and B/model.py each import their own consts.py: in one process, B's run read A's constants
    (Python keeps a module under its plain name), silently, and B's run folder had no consts.py."""
    for folder, damp in (("A", "1.0"), ("B", "50.0")):
        d = tmp_path / folder
        d.mkdir()
        (d / "consts_nqcs_two.py").write_text(f"DAMP = {damp}\n")
        (d / "model_nqcs_two.py").write_text(
            PEND_MODEL.replace("import numpy as np", "import numpy as np\nfrom consts_nqcs_two import DAMP")
                      .replace("- x[1] + u[0]", "- DAMP * x[1] + u[0]"))
        (d / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_two"))
    run_scenario(tmp_path / "A" / "s.toml", tmp_path / "runA")
    run_scenario(tmp_path / "B" / "s.toml", tmp_path / "runB")
    fb = load_scenario(tmp_path / "B" / "s.toml")[1].plant.dynamics
    assert fb(0.0, np.array([0.0, 1.0]), np.zeros(1), {"g": 9.81})[1] == -50.0
    assert (tmp_path / "runB" / "consts_nqcs_two.py").read_text() == "DAMP = 50.0\n"
    a = nqcs.load(tmp_path / "runA" / "results" / "seed_0.npz")
    b = nqcs.load(tmp_path / "runB" / "results" / "seed_0.npz")
    assert not np.array_equal(a.x_p[-1], b.x_p[-1])
    run_scenario(tmp_path / "A" / "s.toml", tmp_path / "runA2")          # A again, after B took the name
    assert (tmp_path / "runA2" / "consts_nqcs_two.py").read_text() == "DAMP = 1.0\n"
    assert np.array_equal(nqcs.load(tmp_path / "runA2" / "results" / "seed_0.npz").x_p, a.x_p)


def test_a_module_of_the_folder_imported_by_the_driver_is_not_copied(tmp_path, monkeypatch):
    """Only what the scenario's modules import is copied: a driver's own module of that folder stays out."""
    import importlib

    d = tmp_path / "src"
    d.mkdir()
    (d / "private_nqcs_notes.py").write_text("TOKEN = 'secret'\n")
    (d / "model_nqcs_alone.py").write_text(PEND_MODEL)
    (d / "s.toml").write_text(PEND.replace("MOD", "model_nqcs_alone"))
    monkeypatch.syspath_prepend(str(d))
    importlib.import_module("private_nqcs_notes")
    run_scenario(d / "s.toml", tmp_path / "run")
    assert not (tmp_path / "run" / "private_nqcs_notes.py").exists()
    assert (tmp_path / "run" / "model_nqcs_alone.py").exists()
