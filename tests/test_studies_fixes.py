"""The defects of the studies audit (issue #13), each with the test that failed before its fix.

Small studies (the tiny loop of studies_helpers); the SIGTERM test is the only one with a few seconds of work.
"""
import copy
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from nqcs.cli import app
from nqcs.studies import StoreError, StudyError, load_study, plan_study, sweep, write_study_report
from studies_helpers import SCENARIO, assert_same_rows, study, write_study

runner = CliRunner()
SRC = Path(__file__).resolve().parents[1] / "src"


def _constant_timing(**random):
    """The tiny loop with constant sampling (T = interval_max = 0.05, Delta = 0.01), 8 replicates, random axes."""
    doc = study(replicates=8, grid={}, random=random)
    t = doc["base"]["networks"][0]["timing"]
    t["law"] = "constant"
    del t["interval_min"]
    return doc


def _check_samples_follow_the_drawn_T(df):
    ok = df[df["status"] == "success"]
    assert len(ok)
    for _, r in ok.iterrows():
        T = r["networks[0].timing.interval_max"]
        # constant timing over a horizon of 1: about 1 / T samples (the base T = 0.05 would give 20)
        assert abs(r["samples[a]"] - 1.0 / T) <= 1.5, (T, r["samples[a]"])


USER = '''
import os
import sys

import numpy as np


def f(t, x, u, p):
    if t > 0.3 and p["mode"] == 1:
        raise ValueError("user dynamics failed on purpose")
    if t > 0.3 and p["mode"] == 2:
        sys.exit(5)
    if t > 0.3 and p["mode"] == 3:
        os._exit(3)                      # the worker process ends abruptly
    return np.array([x[1], -2.0 * x[0] - x[1] + u[0]])


def h(t, x, u, p):
    return np.array([x[0], x[1]])
'''


def _user_study(tmp_path, modes, replicates=1):
    (tmp_path / "userfn_fixes.py").write_text(USER)
    base = copy.deepcopy(SCENARIO)
    base["system"]["plant"] = {"kind": "python", "dynamics": "userfn_fixes:f", "output": "userfn_fixes:h",
                               "n_states": 2, "n_inputs": 1, "n_outputs": 2, "params": {"mode": 0}}
    base["simulation"]["engine"] = "reference"
    doc = study(base=base, replicates=replicates, grid={"system.plant.params.mode": modes})
    return write_study(tmp_path / "u.toml", doc)


# -- 1. a random axis on a model field simulates the drawn value ---------------------------------------------------
@pytest.mark.parametrize("spec", [{"choice": [0.02, 0.04]}, {"uniform": {"low": 0.02, "high": 0.04}}],
                         ids=["choice", "uniform"])
def test_a_random_axis_on_a_model_field_simulates_the_value_its_row_stores(tmp_path, spec):
    doc = _constant_timing(**{"networks[0].timing.interval_max": spec})
    s2 = sweep(doc, tmp_path / "w2.sqlite", workers=2, chunk_size=2)
    assert s2.complete and s2.statuses == {"success": 8}
    df2 = load_study(tmp_path / "w2.sqlite")
    _check_samples_follow_the_drawn_T(df2)
    sweep(doc, tmp_path / "w1.sqlite", workers=1)
    assert_same_rows(df2, load_study(tmp_path / "w1.sqlite"))


def test_a_random_draw_that_makes_a_model_field_invalid_is_an_error_row(tmp_path):
    doc = _constant_timing(**{"networks[0].timing.interval_max": {"normal": {"mean": 0.02, "std": 0.02}}})
    doc["replicates"] = 12
    doc["seed"] = 0                                                   # run 0 draws T < 0 (the warmed-up run)
    assert sweep(doc, tmp_path / "n.sqlite", workers=2, chunk_size=3).complete
    df = load_study(tmp_path / "n.sqlite")
    T = df["networks[0].timing.interval_max"]
    assert (T < 0.01).any() and (T >= 0.01).any()                    # some draws below Delta = 0.01 (or < 0)
    assert (df.loc[T < 0.01, "status"] == "error").all()
    assert df.loc[T < 0.01, "message"].str.contains("interval_max").all()
    _check_samples_follow_the_drawn_T(df)


def test_the_dask_executor_simulates_the_drawn_model_fields_as_local_does(tmp_path):
    pytest.importorskip("distributed")
    doc = _constant_timing(**{"networks[0].timing.interval_max": {"choice": [0.02, 0.04]}})
    sweep(doc, tmp_path / "local.sqlite", workers=2, chunk_size=2)
    sweep(doc, tmp_path / "dask.sqlite", executor="dask", workers=2, chunk_size=2)
    dask = load_study(tmp_path / "dask.sqlite")
    _check_samples_follow_the_drawn_T(dask)
    assert_same_rows(load_study(tmp_path / "local.sqlite"), dask)


# -- 2. the report of a store with error rows ----------------------------------------------------------------------
def test_the_report_of_a_store_with_error_rows_lists_the_failed_runs(tmp_path):
    f = _user_study(tmp_path, [0, 1])
    store = tmp_path / "u.sqlite"
    assert sweep(f, store, workers=1).statuses == {"success": 1, "error": 1}
    res = runner.invoke(app, ["report", str(store)])
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output
    page = (tmp_path / "u.html").read_text()
    assert "Runs that did not succeed (1)" in page and "ValueError: user dynamics failed on purpose" in page


# -- 4. sys.exit() in a user function is an error row --------------------------------------------------------------
@pytest.mark.parametrize("workers", [1, 2])
def test_sys_exit_in_a_user_function_is_an_error_row(tmp_path, workers):
    f = _user_study(tmp_path, [0, 2], replicates=2)
    s = sweep(f, tmp_path / "x.sqlite", workers=workers)
    assert s.complete and s.statuses == {"success": 2, "error": 2}
    df = load_study(tmp_path / "x.sqlite")
    assert set(df.loc[df["status"] == "error", "message"]) == {"SystemExit: 5"}


# -- 10. a report per store ----------------------------------------------------------------------------------------
def test_two_stores_in_one_folder_get_a_report_each(tmp_path):
    sweep(study(replicates=1), tmp_path / "a.sqlite", workers=1)
    sweep(study(replicates=1, name="other"), tmp_path / "b.sqlite", workers=1)
    for name in ("a", "b"):
        res = runner.invoke(app, ["report", str(tmp_path / f"{name}.sqlite")])
        assert res.exit_code == 0 and f"{name}.html" in res.output, res.output
    assert "nqcs study: tiny-study" in (tmp_path / "a.html").read_text()
    assert "nqcs study: other" in (tmp_path / "b.html").read_text()
    assert not (tmp_path / "study.html").exists()


# -- rough edges ---------------------------------------------------------------------------------------------------
def test_set_errors_name_the_set_entry_not_the_base():
    with pytest.raises(StudyError) as e:
        plan_study(study(set={"networks[*].timing.lw": "uniform", "simulation.horizon": "long"}))
    msg = "\n".join(e.value.errors)
    assert "set.\"networks[*].timing.lw\": networks[0].timing.lw: unknown key 'lw'" in msg
    assert "set.\"simulation.horizon\": simulation.horizon = 'long'" in msg


def _masp(**masp):
    doc = study(kind="masp", replicates=1, grid={"networks[0].trigger.rho": [0.2]}, masp=masp)
    return doc


def test_a_masp_window_longer_than_the_horizon_is_refused():
    with pytest.raises(StudyError, match=r"masp\.window = 5: longer than simulation\.horizon = 1"):
        plan_study(_masp(window=5.0))


def test_a_masp_point_that_does_not_track_at_its_own_T_has_a_status_of_its_own(tmp_path):
    s = sweep(_masp(window=0.5, track_tol=1e-9, max_iter=1), tmp_path / "m.sqlite", workers=1)
    assert s.complete and s.statuses == {"not-tracking": 1}
    row = load_study(tmp_path / "m.sqlite").iloc[0]
    assert row["masp_scale"] is None or row["masp_scale"] != row["masp_scale"]
    assert "does not track" in row["message"]
