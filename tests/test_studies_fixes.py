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


# -- 3. export never writes over the store, nor over a file unless --force -----------------------------------------
def test_export_refuses_to_write_over_the_store_and_over_a_file_without_force(tmp_path):
    store = tmp_path / "s.sqlite"
    sweep(study(replicates=1), store, workers=1)
    before = load_study(store)
    (tmp_path / "sub").mkdir()
    for spelling in (store, tmp_path / "sub" / ".." / "s.sqlite", Path(f"{store}-wal")):
        res = runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(spelling)])
        assert res.exit_code == 2 and "the study store" in res.output, res.output
        res = runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(spelling), "--force"])
        assert res.exit_code == 2, res.output
    # through a symlink: the real store's -wal and -shm are its files too
    link = tmp_path / "link.sqlite"
    link.symlink_to(store)
    for target in (Path(f"{store}-wal"), Path(f"{store}-shm")):
        res = runner.invoke(app, ["sweep", "export", str(link), "--parquet", str(target), "--force"])
        assert res.exit_code == 2 and "the study store" in res.output, res.output
    assert_same_rows(load_study(store), before)
    out = tmp_path / "s.parquet"
    assert runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(out)]).exit_code == 0
    stamp = out.stat().st_mtime_ns
    res = runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(out)])
    assert res.exit_code == 2 and "exists" in res.output and "--force" in res.output
    assert out.stat().st_mtime_ns == stamp
    res = runner.invoke(app, ["sweep", "export", str(store), "--parquet", str(out), "--force"])
    assert res.exit_code == 0, res.output
    with pytest.raises(FileExistsError):
        import nqcs.studies

        nqcs.studies.export_parquet(store, out)


# -- 4. sys.exit() in a user function is an error row --------------------------------------------------------------
@pytest.mark.parametrize("workers", [1, 2])
def test_sys_exit_in_a_user_function_is_an_error_row(tmp_path, workers):
    f = _user_study(tmp_path, [0, 2], replicates=2)
    s = sweep(f, tmp_path / "x.sqlite", workers=workers)
    assert s.complete and s.statuses == {"success": 2, "error": 2}
    df = load_study(tmp_path / "x.sqlite")
    assert set(df.loc[df["status"] == "error", "message"]) == {"SystemExit: 5"}


# -- 5. with one worker a run that ends its process is a row, the sweep goes on -----------------------------------
def test_one_local_worker_runs_every_run_in_a_child_so_os_exit_is_a_row(tmp_path):
    f = _user_study(tmp_path, [0, 3, 0.5])
    s = sweep(f, tmp_path / "d.sqlite", workers=1)
    assert s.complete and s.statuses == {"success": 2, "error": 1}
    df = load_study(tmp_path / "d.sqlite")
    bad = df[df["status"] == "error"]
    assert list(bad["system.plant.params.mode"]) == [3]
    assert bad["message"].str.contains("the worker process running it died 3 times").all()
    res = runner.invoke(app, ["sweep", str(f), "--store", str(tmp_path / "c.sqlite"), "--workers", "1", "-q"])
    assert res.exit_code == 0 and "3 of 3 planned runs stored" in res.output, res.output


# -- 6. rows of another plan are never mixed in silently -----------------------------------------------------------
def test_a_store_refuses_the_rows_of_another_plan_unless_told_and_reads_the_latest(tmp_path):
    store = tmp_path / "p.sqlite"
    first = plan_study(study(replicates=1))
    sweep(first, store, workers=1)
    df = load_study(store)
    assert (df["plan_hash"] == first.plan_hash).all()
    # more axis values and replicates: the same plan, only the new runs run
    more = study(replicates=2, grid={"networks[0].timing.interval_max": [0.03, 0.04, 0.05, 0.06],
                                     "networks[0].trigger.rho": [0.0, 0.2]})
    assert plan_study(more).plan_hash == first.plan_hash
    assert sweep(more, store, workers=1).already_stored == 6
    # another [set]: another plan, refused before anything is written
    changed = study(replicates=1, set={"networks[0].timing.interval_min": 0.025})
    with pytest.raises(StoreError, match=r"holds 16 run\(s\) of another plan .* base\.networks\[0\]\.timing"
                                         r"\.interval_min.*--allow-mixed") as e:
        sweep(changed, store, workers=1)
    assert str(store) in str(e.value)
    f = write_study(tmp_path / "changed.toml", changed)
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store), "-q"])
    assert res.exit_code == 2 and "--allow-mixed" in res.output and "--store" in res.output
    assert len(load_study(store)) == 16
    # mixed knowingly: load_study and the report show the latest plan's rows, and say so
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store), "-q", "--allow-mixed"])
    assert res.exit_code == 0, res.output
    latest = load_study(store)
    assert len(latest) == 6 and latest.attrs["other_plan_runs"] == 16
    assert (latest["plan_hash"] == plan_study(changed).plan_hash).all()
    assert len(load_study(store, plans="all")) == 22
    assert "runs of other plans left out" in write_study_report(store).read_text()


def test_a_store_of_format_version_1_is_read_but_never_written(tmp_path):
    store = tmp_path / "v1.sqlite"
    sweep(study(replicates=1), store, workers=1)
    con = sqlite3.connect(store)
    con.execute("UPDATE meta SET value = '1' WHERE key = 'format_version'")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="format version 1 .*sweep into a new store"):
        sweep(study(replicates=1), store, workers=1)
    assert len(load_study(store)) == 6


# -- 7. workers: capped at the work, absurd numbers refused --------------------------------------------------------
def test_workers_are_capped_at_the_chunks_and_absurd_numbers_are_refused(tmp_path):
    from nqcs.studies.executors import LocalExecutor, max_local_workers

    s = sweep(study(replicates=1, grid={"networks[0].trigger.rho": [0.0, 0.1, 0.2]}), tmp_path / "w.sqlite",
              workers=max_local_workers(), chunk_size=1)
    assert s.complete and s.executor == "local (3 workers)"
    with pytest.raises(ValueError, match="at most"):
        LocalExecutor(100_000)
    f = write_study(tmp_path / "s.toml", study())
    res = runner.invoke(app, ["sweep", str(f), "--store", str(tmp_path / "x.sqlite"), "--workers", "100000"])
    assert res.exit_code == 2 and "--workers 100000" in res.output and "at most" in res.output
    assert not (tmp_path / "x.sqlite").exists()


# -- 8. SIGTERM stops the workers too ------------------------------------------------------------------------------
def test_sigterm_stops_the_sweep_and_its_workers_and_the_same_command_resumes(tmp_path):
    psutil = pytest.importorskip("psutil")
    doc = study(replicates=150)                      # 900 runs, a few seconds of work
    doc["base"]["simulation"]["horizon"] = 30.0
    f = write_study(tmp_path / "s.toml", doc)
    store = tmp_path / "s.sqlite"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-c", "from nqcs.cli import app; app()", "sweep", str(f), "--store", str(store),
           "--workers", "2", "--quiet"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        children = []
        while p.poll() is None and time.time() - t0 < 90:
            try:
                con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
                n = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
                con.close()
            except sqlite3.Error:
                n = 0
            children = psutil.Process(p.pid).children(recursive=True)
            if n > 0 and children:
                break
            time.sleep(0.05)
        assert children and p.poll() is None
        p.send_signal(signal.SIGTERM)                # the sweep's process only, as a service manager does
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, out + err
    assert "terminated (SIGTERM)" in out and "run the same command again to resume" in out
    assert "Traceback" not in out + err
    time.sleep(0.5)
    alive = [c.pid for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
    assert alive == [], "worker processes left behind"
    n = len(load_study(store))
    assert 0 < n < 900
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "900 of 900 planned runs stored" in done.stdout, done.stdout + done.stderr


# -- 9. a scheduler address that is none is an invalid option ------------------------------------------------------
@pytest.mark.parametrize("address", ["not an address", "tcp://host", "http://host:8786", "tcp://host:99999"])
def test_an_invalid_scheduler_address_is_refused_with_exit_2(tmp_path, address):
    f = write_study(tmp_path / "s.toml", study())
    res = runner.invoke(app, ["sweep", str(f), "--store", str(tmp_path / "ds.sqlite"), "--executor", "dask",
                              "--scheduler", address])
    assert res.exit_code == 2 and "invalid option" in res.output and "tcp://host:port" in res.output, res.output
    assert "stored so far" not in res.output and not (tmp_path / "ds.sqlite").exists()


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
def test_a_store_in_a_new_folder_and_a_sweep_with_nothing_left_to_run(tmp_path):
    f = write_study(tmp_path / "s.toml", study(replicates=1))
    store = tmp_path / "out" / "sub" / "s.sqlite"
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store), "-q"])
    assert res.exit_code == 0 and store.exists(), res.output
    res = runner.invoke(app, ["sweep", str(f), "--store", str(store)])
    assert res.exit_code == 0 and "all 6 planned run(s) are already stored" in res.output, res.output
    assert "runs/s" not in res.output


def test_messages_for_a_store_that_is_missing_or_no_store(tmp_path):
    res = runner.invoke(app, ["report", str(tmp_path / "nonexist.sqlite")])
    assert res.exit_code == 2 and "no such file" in res.output and "run folder" not in res.output, res.output
    (tmp_path / "notes.sqlite").write_text("hello")
    with pytest.raises(StoreError, match="not an nqcs study store"):
        load_study(tmp_path / "notes.sqlite")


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


def test_a_store_in_a_folder_nobody_may_write_is_read_not_called_damaged(tmp_path):
    """Read-only media, an archive: SQLite cannot make the WAL store's -shm there; reading needs no write."""
    import shutil

    folder = tmp_path / "ro"
    store = folder / "s.sqlite"
    folder.mkdir()
    sweep(study(replicates=1), store, workers=1)
    expected = len(load_study(store))
    for sfx in ("-wal", "-shm"):              # what a folder copied to read-only media holds: the store alone
        f = Path(f"{store}{sfx}")
        if f.exists():
            assert sfx == "-shm" or f.stat().st_size == 0          # nothing left uncheckpointed
            f.unlink()
    code = f"import nqcs; print(len(nqcs.load_study({str(store)!r})))"
    cmd = [sys.executable, "-c", code]
    if os.geteuid() == 0:                       # root ignores file modes: drop the capabilities that let it
        if not shutil.which("setpriv"):
            pytest.skip("running as root without setpriv: a read-only folder cannot be made")
        caps = "-dac_override,-dac_read_search"
        cmd = ["setpriv", f"--bounding-set={caps}", f"--inh-caps={caps}"] + cmd
    folder.chmod(0o555)
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                             env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    finally:
        folder.chmod(0o755)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == str(expected)


def test_stores_of_one_stem_in_one_folder_never_share_a_report(tmp_path):
    """runs.sqlite and runs.db: a page each; a page that another store wrote is never overwritten."""
    from nqcs.studies.report import default_report_path

    sweep(study(replicates=1), tmp_path / "runs.sqlite", workers=1)
    sweep(study(replicates=1, name="other"), tmp_path / "runs.db", workers=1)
    assert default_report_path(tmp_path / "runs.db") == tmp_path / "runs.db.html"
    for name, page in (("runs.sqlite", "runs.html"), ("runs.db", "runs.db.html")):
        res = runner.invoke(app, ["report", str(tmp_path / name)])
        assert res.exit_code == 0 and page in res.output, res.output
    assert "nqcs study: tiny-study" in (tmp_path / "runs.html").read_text()
    assert "nqcs study: other" in (tmp_path / "runs.db.html").read_text()
    # a store without a suffix would take runs.html, runs.sqlite's page: refused, and the page is kept
    (tmp_path / "runs").write_bytes((tmp_path / "runs.db").read_bytes())
    before = (tmp_path / "runs.html").read_text()
    res = runner.invoke(app, ["report", str(tmp_path / "runs")])
    assert res.exit_code == 2 and "is the report of another store" in res.output and "--out" in res.output, res.output
    assert (tmp_path / "runs.html").read_text() == before
    res = runner.invoke(app, ["report", str(tmp_path / "runs"), "--out", str(tmp_path / "plain.html")])
    assert res.exit_code == 0 and "nqcs study: other" in (tmp_path / "plain.html").read_text(), res.output
    # the report of the same store is rewritten in place
    res = runner.invoke(app, ["report", str(tmp_path / "runs.sqlite")])
    assert res.exit_code == 0, res.output


def test_report_out_makes_its_folder_and_never_takes_another_stores_page(tmp_path):
    sweep(study(replicates=1), tmp_path / "a.sqlite", workers=1)
    sweep(study(replicates=1, name="other"), tmp_path / "b.sqlite", workers=1)
    res = runner.invoke(app, ["report", str(tmp_path / "a.sqlite"), "--out", str(tmp_path / "no" / "such" / "r.html")])
    assert res.exit_code == 0 and "tiny-study" in (tmp_path / "no" / "such" / "r.html").read_text(), res.output
    res = runner.invoke(app, ["report", str(tmp_path / "a.sqlite"), "--out", str(tmp_path)])
    assert res.exit_code == 2 and "cannot write the report" in res.output, res.output
    assert runner.invoke(app, ["report", str(tmp_path / "a.sqlite")]).exit_code == 0
    before = (tmp_path / "a.html").read_text()
    res = runner.invoke(app, ["report", str(tmp_path / "b.sqlite"), "--out", str(tmp_path / "a.html")])
    assert res.exit_code == 2 and "is the report of another store" in res.output and "remove it" in res.output
    assert (tmp_path / "a.html").read_text() == before


def test_a_report_never_overwrites_a_file_that_nqcs_did_not_write(tmp_path):
    """A second store named runs.html (runs.sqlite's default page), another store given as --out, a user's own
    page: each refused, each left as it was."""
    sweep(study(replicates=1), tmp_path / "runs.sqlite", workers=1)
    (tmp_path / "runs.html").write_bytes((tmp_path / "runs.sqlite").read_bytes())
    before = (tmp_path / "runs.html").read_bytes()
    res = runner.invoke(app, ["report", str(tmp_path / "runs.sqlite")])
    assert res.exit_code == 2 and "is a study store" in res.output and "--out" in res.output, res.output
    assert (tmp_path / "runs.html").read_bytes() == before
    sweep(study(replicates=1, name="other"), tmp_path / "b.sqlite", workers=1)
    res = runner.invoke(app, ["report", str(tmp_path / "runs.sqlite"), "--out", str(tmp_path / "b.sqlite")])
    assert res.exit_code == 2 and "is a study store" in res.output, res.output
    (tmp_path / "mine.html").write_text("<html>my notes</html>")
    res = runner.invoke(app, ["report", str(tmp_path / "runs.sqlite"), "--out", str(tmp_path / "mine.html")])
    assert res.exit_code == 2 and "not a report that nqcs wrote" in res.output, res.output
    assert (tmp_path / "mine.html").read_text() == "<html>my notes</html>"
    res = runner.invoke(app, ["report", str(tmp_path / "runs.sqlite"), "--out", str(tmp_path / "new.html")])
    assert res.exit_code == 0
    assert runner.invoke(app, ["report", str(tmp_path / "runs.sqlite"), "--out", str(tmp_path / "new.html")]
                         ).exit_code == 0                          # its own page: rewritten


def test_a_report_refuses_a_pipe_and_side_files_and_follows_links_and_moved_folders(tmp_path):
    import os
    import shutil

    real = tmp_path / "real"
    real.mkdir()
    sweep(study(replicates=1), real / "runs.sqlite", workers=1)
    os.mkfifo(tmp_path / "fifo.html")                     # opened for reading, it would block for ever
    res = runner.invoke(app, ["report", str(real / "runs.sqlite"), "--out", str(tmp_path / "fifo.html")])
    assert res.exit_code == 2 and "not a regular file" in res.output, res.output
    for side in ("runs.sqlite-journal", "runs.sqlite-wal", "runs.sqlite-shm"):
        res = runner.invoke(app, ["report", str(real / "runs.sqlite"), "--out", str(real / side)])
        assert res.exit_code == 2 and "beside the store" in res.output, res.output
    (tmp_path / "notes.txt").write_text("<title>nqcs study: x</title> my notes")
    res = runner.invoke(app, ["report", str(real / "runs.sqlite"), "--out", str(tmp_path / "notes.txt")])
    assert res.exit_code == 2 and (tmp_path / "notes.txt").read_text().endswith("my notes"), res.output
    assert runner.invoke(app, ["report", str(real / "runs.sqlite")]).exit_code == 0
    (tmp_path / "link.html").symlink_to(real / "runs.html")
    res = runner.invoke(app, ["report", str(real / "runs.sqlite"), "--out", str(tmp_path / "link.html")])
    assert res.exit_code == 0 and (tmp_path / "link.html").is_symlink(), res.output
    # a folder moved, or copied, keeps a page naming the old place: its report is rewritten, not refused
    shutil.copytree(real, tmp_path / "copy")
    assert runner.invoke(app, ["report", str(tmp_path / "copy" / "runs.sqlite")]).exit_code == 0
    shutil.move(str(real), str(tmp_path / "moved"))
    res = runner.invoke(app, ["report", str(tmp_path / "moved" / "runs.sqlite")])
    assert res.exit_code == 0, res.output
    assert str((tmp_path / "moved" / "runs.sqlite").resolve()) in (tmp_path / "moved" / "runs.html").read_text()
