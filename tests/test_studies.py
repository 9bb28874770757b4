"""nqcs.studies: study files, plans, the SQLite store, sweeps, failures as rows, the command line."""
import copy
import hashlib
import json
import os
import sqlite3
import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import nqcs
from nqcs.cli import app
from nqcs.studies import StoreError, StudyError, load_study, plan_study, sweep
from nqcs.studies.plan import canonical
from studies_helpers import SCENARIO, assert_same_rows, study, write_study

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
runner = CliRunner()


def _errors(doc):
    with pytest.raises(StudyError) as e:
        plan_study(doc)
    return "\n".join(e.value.errors)


# -- plans ------------------------------------------------------------------------------------
def test_a_plan_crosses_the_grid_spawns_seeds_per_replicate_and_keys_every_run():
    p = plan_study(study())
    assert len(p.points) == 6 and len(p.runs) == 12
    assert [r.params for r in p.runs[:2]] == [{"networks[0].timing.interval_max": 0.03, "networks[0].trigger.rho": 0.0}] * 2
    assert {r.seed for r in p.runs} == {(7, (0, 0)), (7, (1, 0))}           # common random numbers over points
    assert len({r.key for r in p.runs}) == 12
    # the key is the SHA-256 of the canonical JSON of (kind, masp, version, resolved scenario, seed)
    r = p.runs[3]
    doc = {"kind": "runs", "masp": None, "nqcs": nqcs.__version__, "scenario": json.loads(p.points[r.point].resolved_json),
           "seed": {"entropy": 7, "spawn_key": [1, 0]}}
    assert r.key == hashlib.sha256(canonical(doc).encode()).hexdigest()
    assert [x.key for x in plan_study(study()).runs] == [x.key for x in p.runs]       # the same on every call
    dup = plan_study(study(grid={"networks[0].trigger.rho": [0.1, 0.1, 0.2]}))
    assert len(dup.runs) == 4 and dup.duplicates == 2                       # identical inputs are one run
    ind = plan_study(study(seeds="independent"))
    assert len({r.seed for r in ind.runs}) == 12
    longer = copy.deepcopy(study())
    longer["base"]["simulation"]["horizon"] = 2.0
    assert not {r.key for r in plan_study(longer).runs} & {r.key for r in p.runs}


def test_axes_linspace_logspace_zip_wildcards_set_and_random():
    doc = study(replicates=1, grid={"networks[*].timing.interval_max": {"logspace": [0.03, 0.12, 3]}},
                zip=[{"networks[0].trigger.rho": {"linspace": [0.0, 0.2, 2]}, "simulation.horizon": [0.5, 1.0]}],
                set={"networks[0].timing.delay_max": 0.005},
                random={"initial.xp0": {"normal": {"mean": [1.0, 0.0], "std": 0.1}}})
    p = plan_study(doc)
    assert len(p.runs) == 6
    assert sorted({r.params["networks[*].timing.interval_max"] for r in p.runs}) == pytest.approx([0.03, 0.06, 0.12])
    assert {(r.params["networks[0].trigger.rho"], r.params["simulation.horizon"]) for r in p.runs} == {(0.0, 0.5),
                                                                                                       (0.2, 1.0)}
    assert all(p.points[r.point].doc["networks"][0]["timing"]["delay_max"] == 0.005 for r in p.runs)
    xs = [r.params["initial.xp0[0]"] for r in p.runs]
    assert len(set(xs)) == 1                       # one replicate: replicate 0 draws the same state at every point
    assert xs[0] != 1.0 and "initial.xp0[1]" in p.runs[0].params
    ind = plan_study({**doc, "seeds": "independent"})
    assert len({r.params["initial.xp0[0]"] for r in ind.runs}) == 6


def test_study_errors_name_the_field_path_and_the_value():
    msg = _errors(study(replicate=3))
    assert "replicate: unknown key 'replicate'; did you mean 'replicates'?" in msg
    msg = _errors(study(grid={"networks[0].timing.interval_max": {"linspace": [0.01, "x", 0]}}))
    assert 'grid."networks[0].timing.interval_max".linspace[1] = \'x\': must be a finite number' in msg
    assert 'linspace[2] = 0: an empty axis' in msg
    assert 'grid."networks[0].trigger.rho" = []: an empty axis' in _errors(study(grid={"networks[0].trigger.rho": []}))
    assert "networks has 1 entries, so [3] names nothing" in _errors(
        study(grid={"networks[3].timing.interval_max": [0.1]}))
    msg = _errors(study(grid={"networks[0].timing.intervl_max": [0.1]}))
    assert "unknown key 'intervl_max'; did you mean 'interval_max'?" in msg
    assert "is not a key" in _errors(study(grid={"networks[0]..x": [1]}))
    assert "zip[0]: its axes advance together and need equal lengths" in _errors(
        study(zip=[{"networks[0].tau0": [0.0, 0.01], "simulation.horizon": [1.0]}]))
    assert "random.\"initial.xp0\".normal.std = -1: must be >= 0" in _errors(
        study(random={"initial.xp0": {"normal": {"mean": 0.0, "std": -1}}}))
    assert "networks[0].trigger.rho sets networks[0].trigger.rho, which grid.\"networks[0].trigger.rho\" sets" in _errors(
        study(zip=[{"networks[*].trigger.rho": [0.1]}]))
    assert "base = 'nowhere.toml': cannot read the scenario file" in _errors(study(base="nowhere.toml"))
    assert "masp.networks[0] = 'zz': no such network" in _errors(study(kind="masp", masp={"networks": ["zz"]}))


def test_extreme_studies_are_refused_before_anything_runs_with_the_planned_count():
    msg = _errors(study(grid={"networks[0].timing.interval_max": {"linspace": [0.01, 0.05, 1_000_000]}}))
    assert "the study plans 2,000,000 runs (grid 1000000, replicates 2), more than max_runs = 100,000" in msg
    msg = _errors(study(grid={"networks[0].timing.delay_max": [0.0, 0.04, 0.06]}, replicates=1))
    assert "1 of the 3 points (grid 3, replicates 1: 3 runs) are not valid scenarios" in msg
    assert "point (networks[0].timing.delay_max = 0.06): networks[0].timing.delay_max = 0.06: must not exceed" in msg
    p = plan_study(study(grid={"networks[0].timing.delay_max": [0.0, 0.04, 0.06]}, replicates=1, on_invalid="skip"))
    assert len(p.runs) == 2 and len(p.skipped) == 1
    assert "every one of the 1 points is invalid" in _errors(
        study(grid={"networks[0].timing.delay_max": [0.06]}, on_invalid="skip"))


# -- sweeps -----------------------------------------------------------------------------------
def test_one_worker_and_two_give_the_same_rows_and_a_second_sweep_runs_nothing(tmp_path):
    s1 = sweep(study(), tmp_path / "a.sqlite", workers=1)
    assert (s1.planned, s1.ran, s1.stored, s1.complete) == (12, 12, 12, True)
    s2 = sweep(study(), tmp_path / "b.sqlite", workers=2, chunk_size=2)
    assert s2.ran == 12
    a, b = load_study(tmp_path / "a.sqlite"), load_study(tmp_path / "b.sqlite")
    assert_same_rows(a, b)
    again = sweep(study(), tmp_path / "a.sqlite", workers=2)
    assert (again.already_stored, again.ran, again.stored) == (12, 0, 12)
    assert len(load_study(tmp_path / "a.sqlite")) == 12
    # the columns: parameters by path, counts per network and per node, the run's seed
    row = a.iloc[0]
    for c in ("networks[0].timing.interval_max", "samples[a]", "transmissions[a]", "transmissions[a.y]",
              "samples[a.u]", "saturations[a]", "mu_underflow_t[a]", "max_inter_transmission[a]", "wall_s",
              "final_tracking_error", "max_tracking_error", "status", "message", "warnings", "model_hash"):
        assert c in a.columns, c
    assert row["transmissions[a]"] == row["transmissions[a.y]"] + row["transmissions[a.u]"]
    assert a.attrs["columns"]["networks[0].timing.interval_max"] == "param"
    # a run is redone by nqcs.simulate with the seed the row names
    r = a[(a["point"] == 5) & (a["replicate"] == 1)].iloc[0]
    from nqcs.scenario import parse_scenario_doc
    doc = copy.deepcopy(SCENARIO)
    doc["networks"][0]["timing"]["interval_max"] = 0.05
    doc["networks"][0]["trigger"]["rho"] = 0.2
    _, system = parse_scenario_doc(doc)
    sd = json.loads(r["seed"])
    res = nqcs.simulate(system, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], max_step=0.01,
                        seed=np.random.SeedSequence(sd["entropy"], spawn_key=tuple(sd["spawn_key"])))
    assert int(res.transmissions[0]) == r["transmissions[a]"] and int(res.samples[0]) == r["samples[a]"]
    assert float(res.tracking_error_norm()[-1]) == r["final_tracking_error"]


USER = '''
import numpy as np


def f(t, x, u, p):
    if t > p["t_fail"]:
        raise ValueError("user dynamics failed on purpose")
    return np.array([x[1], -2.0 * x[0] - x[1] + u[0]])


def h(t, x, u, p):
    return np.array([x[0], x[1]])
'''


def test_diverged_runs_and_user_exceptions_are_rows_and_the_study_goes_on(tmp_path):
    (tmp_path / "userfn_studies.py").write_text(USER)
    base = copy.deepcopy(SCENARIO)
    base["system"]["plant"] = {"kind": "python", "dynamics": "userfn_studies:f", "output": "userfn_studies:h",
                               "n_states": 2, "n_inputs": 1, "n_outputs": 2, "params": {"t_fail": 5.0}}
    base["simulation"]["engine"] = "reference"
    doc = study(base=base, replicates=1, grid={"system.plant.params.t_fail": [0.3, 5.0],
                                              "simulation.max_norm": [1e-3, 1e8]})
    f = write_study(tmp_path / "s.toml", doc)
    s = sweep(f, tmp_path / "s.sqlite", workers=1)
    assert s.complete and s.stored == 4
    df = load_study(tmp_path / "s.sqlite").set_index(["system.plant.params.t_fail", "simulation.max_norm"])
    assert df.loc[(0.3, 1e8), "status"] == "error"
    assert "ValueError: user dynamics failed on purpose" in df.loc[(0.3, 1e8), "message"]
    assert df.loc[(5.0, 1e-3), "status"] == "diverged" and df.loc[(5.0, 1e-3), "message"]
    assert df.loc[(5.0, 1e8), "status"] == "success"


# -- the store --------------------------------------------------------------------------------
def _snapshot(path):
    return {p.name: p.read_bytes() for p in sorted(path.parent.iterdir()) if p.name.startswith(path.name)}


def _refused(tmp_path, store, match):
    before = _snapshot(store)
    with pytest.raises(StoreError, match=match) as e:
        sweep(study(), store, workers=1)
    assert str(store) in str(e.value)
    assert _snapshot(store) == before
    res = runner.invoke(app, ["sweep", str(write_study(tmp_path / "s.toml", study())), "--store", str(store), "-q"])
    assert res.exit_code == 2 and str(store) in res.output and "Traceback" not in res.output
    assert _snapshot(store) == before


def test_a_corrupt_a_foreign_and_a_read_only_file_are_refused_and_left_as_they_were(tmp_path):
    bad = tmp_path / "corrupt.sqlite"
    bad.write_bytes(os.urandom(5000))
    _refused(tmp_path, bad, "not an SQLite database")
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE users (name TEXT)")
    con.execute("INSERT INTO users VALUES ('x')")
    con.commit()
    con.close()
    _refused(tmp_path, foreign, "not an nqcs study store .its tables: users.")
    good = tmp_path / "ro.sqlite"
    sweep(study(replicates=1), good, workers=1)
    damaged = tmp_path / "damaged.sqlite"
    data = bytearray(good.read_bytes())
    data[4096:8192] = os.urandom(4096)                        # a page of the store overwritten
    damaged.write_bytes(bytes(data))
    with pytest.raises(StoreError, match="damaged"):
        sweep(study(), damaged, workers=1)
    os.chmod(good, 0o444)
    try:
        _refused(tmp_path, good, "read-only")
    finally:
        os.chmod(good, 0o644)
    with pytest.raises(StoreError, match="not an nqcs study store"):
        load_study(foreign)


def test_a_locked_store_is_refused_and_left_as_it_was(tmp_path):
    store = tmp_path / "s.sqlite"
    sweep(study(replicates=1), store, workers=1)
    con = sqlite3.connect(store, isolation_level=None)
    con.execute("BEGIN EXCLUSIVE")                            # another process in the middle of a write
    try:
        _refused(tmp_path, store, "locked by another process")
    finally:
        con.execute("ROLLBACK")
        con.close()
    import fcntl                                              # another nqcs sweep writing to it
    fd = os.open(store, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        _refused(tmp_path, store, "another nqcs sweep is writing to this store")
    finally:
        os.close(fd)
    assert len(load_study(store)) == 6


def test_a_store_belongs_to_one_study(tmp_path):
    store = tmp_path / "s.sqlite"
    sweep(study(replicates=1), store, workers=1)
    with pytest.raises(StoreError, match="holds the runs of study 'tiny-study', not 'other'"):
        sweep(study(name="other"), store, workers=1)


# -- the command line -------------------------------------------------------------------------
def test_nqcs_sweep_export_and_report(tmp_path):
    f = write_study(tmp_path / "s.toml", study())
    store = tmp_path / "runs.sqlite"
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "12 of 12 planned runs stored" in res.output and "runs/s" in res.output
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store), "--quiet"])
    assert res.exit_code == 0 and "(12 before, 0 now" in res.output and "runs/s" not in res.output
    res = runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(tmp_path / "runs.parquet")])
    assert res.exit_code == 0, res.output
    import pandas as pd
    back = pd.read_parquet(tmp_path / "runs.parquet")
    assert_same_rows(back, load_study(store))
    res = runner.invoke(app, ["report", str(store)])
    assert res.exit_code == 0, res.output
    page = (tmp_path / "runs.html").read_text()
    assert "nqcs study: tiny-study" in page and "Heat maps over networks[0].timing.interval_max and " \
                                               "networks[0].trigger.rho" in page
    assert page.count("data:image/png;base64,") >= 3


def test_nqcs_sweep_refuses_bad_input_with_exit_2_and_writes_nothing(tmp_path):
    store = tmp_path / "runs.sqlite"
    f = write_study(tmp_path / "bad.toml", study(grid={"networks[0].timing.intervl_max": [0.1]}))
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store)])
    assert res.exit_code == 2 and "did you mean 'interval_max'?" in res.output and "Traceback" not in res.output
    (tmp_path / "broken.toml").write_text("name = [")
    res = runner.invoke(app, ["sweep", str(tmp_path / "broken.toml"), "--store", str(store)])
    assert res.exit_code == 2 and "not valid TOML" in res.output
    ok = write_study(tmp_path / "ok.toml", study())
    for args, msg in ((["sweep", str(ok)], "--store: required"),
                      (["sweep", str(ok), "--store", str(store), "--executor", "spark"], "use 'local' or 'dask'"),
                      (["sweep", str(ok), "--store", str(store), "--scheduler", "tcp://x:1"], "--executor dask"),
                      (["sweep", "export", str(store)], "usage: nqcs sweep export"),
                      (["report", str(ok)], "not an SQLite database")):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and msg in res.output, (args, res.output)
    assert not store.exists()


# -- the examples, at a reduced size -----------------------------------------------------------
def _reduced(name, **changes):
    doc = tomllib.loads((EXAMPLES / name).read_text())
    doc["base"] = str(EXAMPLES / doc["base"])
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(doc.get(k), dict):
            doc[k].update(v)
        else:
            doc[k] = v
    return doc


def test_the_rr_T_delta_example_runs_at_a_reduced_size(tmp_path):
    full = plan_study(EXAMPLES / "study_rr_T_delta.toml")
    assert len(full.runs) == 54 and len(full.points) == 18
    doc = _reduced("study_rr_T_delta.toml", replicates=2, set={"simulation.horizon": 2.0},
                   grid={"networks[*].timing.interval_max": [0.01, 0.02], "networks[*].timing.delay_max": [0.0, 0.003]})
    s = sweep(doc, tmp_path / "rr.sqlite", workers=2)
    assert s.complete and s.statuses == {"success": 8}
    df = load_study(tmp_path / "rr.sqlite")
    # sampling less often transmits less
    m = df.groupby("networks[*].timing.interval_max")["samples"].mean()
    assert m[0.02] < m[0.01]
    nqcs.studies.write_study_report(tmp_path / "rr.sqlite")
    assert "Transmissions and tracking error against networks[*].timing.delay_max" in \
        (tmp_path / "rr.html").read_text()


def test_the_tod_masp_example_runs_at_a_reduced_size_beside_the_certified_curve(tmp_path):
    full = plan_study(EXAMPLES / "study_tod_masp.toml")
    assert full.study.kind == "masp" and len(full.runs) == 6
    doc = _reduced("study_tod_masp.toml", set={"simulation.horizon": 8.0},
                   grid={"networks[*].timing.delay_max": [0.0, 0.0125]}, masp={"window": 3.0, "rel_tol": 0.1})
    s = sweep(doc, tmp_path / "m.sqlite", workers=1)
    assert s.complete
    df = load_study(tmp_path / "m.sqlite").sort_values("point")
    assert (df["status"] == "success").all()
    assert (df["masp_scale"] >= 1).all() and (df["masp_T[arm1]"] > 0.0125 - 1e-12).all()
    assert list(df["masp_Delta[arm2]"]) == [0.0, 0.0125]
    from nqcs.studies.masp import certified_curves
    cert = certified_curves(json.loads(df.attrs["studies"][-1]["base"]))
    assert set(cert["curves"]) == {"arm1", "arm2"} and cert["reason"] is None
    # Theorem 1 is conservative here: the empirical MASP lies above the certified one at Delta = 0
    assert df["masp_T[arm2]"].iloc[0] > cert["curves"]["arm2"]["T"][0]
    page = nqcs.studies.write_study_report(tmp_path / "m.sqlite").read_text()
    assert "Empirical MASP-MAD curve beside the certified one" in page


def test_the_readme_and_docs_show_the_example_study_as_it_is():
    import re

    readme = (EXAMPLES.parent / "README.md").read_text()
    block = re.search(r"## Studies.*?```toml\n(.*?)```", readme, flags=re.S).group(1)
    shown = tomllib.loads(block)
    real = tomllib.loads((EXAMPLES / "study_rr_T_delta.toml").read_text())
    assert {k: real[k] for k in shown} == shown
    docs = (EXAMPLES.parent / "docs" / "studies.md").read_text()
    for name in ("test_a_sweep_killed_three_times_and_resumed_stores_exactly_the_uninterrupted_rows",
                 "test_a_dask_worker_killed_mid_study_loses_no_run_and_duplicates_none",
                 "test_a_run_that_kills_its_local_worker_is_given_up_alone_and_the_study_completes",
                 "test_diverged_runs_and_user_exceptions_are_rows_and_the_study_goes_on"):
        assert name in docs


def test_a_choice_of_mixed_values_exports_and_reports(tmp_path):
    doc = study(replicates=3, grid={}, random={"networks[0].protocol": {"choice": ["rr", "tod"]}})
    s = sweep(doc, tmp_path / "c.sqlite", workers=1, progress=True)
    assert s.complete
    df = load_study(tmp_path / "c.sqlite")
    assert set(df["networks[0].protocol"]) <= {"rr", "tod"}
    nqcs.studies.export_parquet(tmp_path / "c.sqlite", tmp_path / "c.parquet")
    page = nqcs.studies.write_study_report(tmp_path / "c.sqlite").read_text()
    assert "Spread over 3 runs" in page


def test_the_stored_metrics_are_those_of_the_result_object():
    from nqcs.examples import robot_arms as ra
    from nqcs.studies.runner import metrics

    res = nqcs.simulate(ra.build("tod", "event", T=0.014, Delta=0.0025), 3.0, xp0=ra.XP0, xr0=ra.XR0, seed=1)
    m = metrics(res)
    assert m["samples"] == int(res.samples.sum()) and m["transmissions"] == int(res.transmissions.sum())
    for i, name in enumerate(res.network_names):
        assert m[f"transmissions[{name}]"] == int(res.transmissions[i])
        assert m[f"saturations[{name}]"] == int(res.saturations(i).sum())
        tt = res.transmission_times(i)
        assert m[f"max_inter_transmission[{name}]"] == float(np.diff(tt).max())
        for k, node in enumerate(res.node_names[i]):
            assert m[f"samples[{name}.{node}]"] == int(res.node_samples(i)[k])
            assert m[f"transmissions[{name}.{node}]"] == int(res.node_transmissions(i)[k])
            assert m[f"saturations[{name}.{node}]"] == int(res.saturations(i)[k])
    assert m["max_tracking_error"] == res.meta["max_tracking_error"]
    assert m["final_tracking_error"] == float(res.tracking_error_norm()[-1])


def test_a_worker_builds_each_model_once_and_chunks_carry_their_points(monkeypatch):
    import nqcs.compile as compile_pkg
    from nqcs.studies import runner

    p = plan_study(study(replicates=4))
    chunks = runner.make_chunks(p, p.runs, 8)
    assert [len(c["runs"]) for c in chunks] == [8, 8, 8] and all(len(c["points"]) == 2 for c in chunks)
    built = []
    real = compile_pkg.compile_model
    monkeypatch.setattr(compile_pkg, "compile_model", lambda s: built.append(1) or real(s))
    monkeypatch.setattr(runner, "_MODELS", {})
    rows = [row for c in chunks for row in runner.run_chunk(c)]
    assert len(rows) == 24 and len(built) == 6                 # six points: six models for 24 runs
    assert {r["status"] for r in rows} == {"success"}


def test_a_method_axis_runs_each_row_with_its_method(tmp_path):
    """``simulation.method`` (and rtol) reach every run of a sweep: each row equals nqcs.simulate with them."""
    import copy

    from nqcs.scenario import parse_scenario_doc

    base = copy.deepcopy(SCENARIO)
    del base["simulation"]["max_step"]                  # the method's own default (1e-3 for rk4, none for rk45)
    doc = study(base=base, replicates=1, grid={"simulation.method": ["rk4", "rk45"]})
    doc["set"] = {"simulation.rtol": 1e-6}
    sweep(doc, tmp_path / "m.sqlite", workers=1)
    df = load_study(tmp_path / "m.sqlite").sort_values("point")
    assert df["simulation.method"].tolist() == ["rk4", "rk45"]
    errs = []
    for _, row in df.iterrows():
        d = copy.deepcopy(base)
        d["simulation"].update(method=row["simulation.method"], rtol=1e-6)
        _, sysm = parse_scenario_doc(d, "s")
        seed = json.loads(row["seed"])
        res = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], method=row["simulation.method"], rtol=1e-6,
                            seed=np.random.SeedSequence(seed["entropy"], spawn_key=tuple(seed["spawn_key"])))
        errs.append(res.tracking_error_norm()[-1])
        assert row["final_tracking_error"] == errs[-1]
    assert errs[0] != errs[1]
