"""What survives: a sweep killed with SIGKILL and resumed, a Dask worker killed mid-study, every executor's rows.

The studies are small (the tiny loop of studies_helpers, about a second of work per executor),
so that these run in ``make test``.
"""
import os
import random
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from nqcs.studies import load_study, sweep
from studies_helpers import assert_same_rows, study, write_study

SRC = Path(__file__).resolve().parents[1] / "src"


def _long_study(**kw):
    doc = study(replicates=150, **kw)               # 6 points x 150 = 900 runs
    doc["base"]["simulation"]["horizon"] = 30.0        # a few seconds of work: the kills land mid-study
    return doc


def _rows(store):
    try:
        con = sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _cli(args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    return [sys.executable, "-c", "from nqcs.cli import app; app()", *args], env


def test_a_sweep_killed_three_times_and_resumed_stores_exactly_the_uninterrupted_rows(tmp_path):
    doc = _long_study()
    f = write_study(tmp_path / "s.toml", doc)
    store = tmp_path / "killed.sqlite"
    cmd, env = _cli(["sweep", str(f), "--store", str(store), "--workers", "2", "--quiet"])
    rng = random.Random(13)
    kills = 0
    counts = []
    for _ in range(3):
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        t0 = time.time()
        start = _rows(store)
        while p.poll() is None and _rows(store) <= start and time.time() - t0 < 60:
            time.sleep(0.02)                           # some batch of this attempt is committed: the study runs
        time.sleep(rng.uniform(0.0, 0.3))               # then a random moment
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)            # the sweep and its workers, with no warning
            kills += 1
        p.wait()
        p.stderr.close()
        counts.append(_rows(store))
    assert kills >= 2, counts                           # the kills landed while the study was running
    assert counts[0] < 900
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "900 of 900 planned runs stored" in p.stdout
    killed = load_study(store)
    assert len(killed) == 900 and killed["key"].is_unique
    con = sqlite3.connect(store)
    assert con.execute("SELECT COUNT(*), COUNT(DISTINCT key) FROM runs").fetchone() == (900, 900)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    sweep(doc, tmp_path / "clean.sqlite", workers=2)
    assert_same_rows(killed, load_study(tmp_path / "clean.sqlite"))


def test_the_dask_executor_gives_the_local_rows_bit_for_bit(tmp_path):
    pytest.importorskip("distributed")
    doc = study(random={"initial.xp0": {"uniform": {"low": [-1.0, -1.0], "high": [1.0, 1.0]}}})
    sweep(doc, tmp_path / "local.sqlite", workers=1)
    s = sweep(doc, tmp_path / "dask.sqlite", executor="dask", workers=2, chunk_size=3)
    assert s.complete and s.executor.startswith("dask")
    assert_same_rows(load_study(tmp_path / "local.sqlite"), load_study(tmp_path / "dask.sqlite"))


def test_a_dask_worker_killed_mid_study_loses_no_run_and_duplicates_none(tmp_path):
    distributed = pytest.importorskip("distributed")
    import logging

    doc = _long_study()
    store = tmp_path / "dask.sqlite"
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    try:
        client.wait_for_workers(2)
        out = {}

        def run():
            try:
                out["summary"] = sweep(doc, store, executor="dask", scheduler=cluster.scheduler_address, chunk_size=30)
            except BaseException as err:  # noqa: BLE001 - reported by the assertion below
                out["error"] = err

        th = threading.Thread(target=run)
        th.start()
        t0 = time.time()
        while _rows(store) < 60 and th.is_alive() and time.time() - t0 < 120:
            time.sleep(0.02)
        pids = client.run(os.getpid)
        victim = sorted(pids.values())[0]
        os.kill(victim, signal.SIGKILL)                 # one worker process dies mid-study
        done_at_kill = _rows(store)
        th.join(300)
        assert not th.is_alive()
        assert "error" not in out, out.get("error")
        s = out["summary"]
        assert done_at_kill < 900, "the study finished before the worker was killed"
        assert s.complete and s.stored == 900 and s.statuses == {"success": 900}
        df = load_study(store)
        assert len(df) == 900 and df["key"].is_unique
    finally:
        client.close()
        cluster.close()


DIES = '''
import os

import numpy as np


def f(t, x, u, p):
    if p["die"] > 0 and t > 0.2:
        os._exit(3)                      # the worker process ends abruptly, as if killed
    return np.array([x[1], -2.0 * x[0] - x[1] + u[0]])


def h(t, x, u, p):
    return np.array([x[0], x[1]])
'''


def test_a_run_that_kills_its_local_worker_is_given_up_alone_and_the_study_completes(tmp_path):
    import copy

    from studies_helpers import SCENARIO

    (tmp_path / "dies_studies.py").write_text(DIES)
    base = copy.deepcopy(SCENARIO)
    base["system"]["plant"] = {"kind": "python", "dynamics": "dies_studies:f", "output": "dies_studies:h",
                               "n_states": 2, "n_inputs": 1, "n_outputs": 2, "params": {"die": 0.0}}
    base["simulation"]["engine"] = "reference"
    doc = study(base=base, replicates=3, grid={"system.plant.params.die": [0.0, 1.0, -1.0, -2.0]})
    s = sweep(write_study(tmp_path / "s.toml", doc), tmp_path / "s.sqlite", workers=2, chunk_size=4)
    assert s.complete and s.statuses == {"success": 9, "error": 3}
    df = load_study(tmp_path / "s.sqlite")
    bad = df[df["status"] == "error"]
    assert set(bad["system.plant.params.die"]) == {1.0}
    assert bad["message"].str.contains("the worker process running it died 3 times").all()


def test_ctrl_c_stops_the_sweep_with_130_and_keeps_what_finished(tmp_path):
    f = write_study(tmp_path / "s.toml", _long_study())
    store = tmp_path / "s.sqlite"
    cmd, env = _cli(["sweep", str(f), "--store", str(store), "--workers", "2", "--quiet"])
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    t0 = time.time()
    while p.poll() is None and _rows(store) == 0 and time.time() - t0 < 60:
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGINT)                       # Ctrl-C reaches the sweep and its workers
    out, err = p.communicate(timeout=60)
    assert p.returncode == 130, out + err
    assert "interrupted" in out and "run the same command again to resume" in out and "Traceback" not in out + err
    n = _rows(store)
    assert 0 < n < 900
    df = load_study(store)
    assert len(df) == n and df["key"].is_unique and set(df["status"]) == {"success"}


def test_a_scheduler_that_does_not_answer_is_refused_and_writes_no_store(tmp_path):
    pytest.importorskip("distributed")
    from nqcs.studies import DaskExecutor, ExecutorError

    with pytest.raises(ExecutorError, match="cannot connect to a Dask scheduler"):
        sweep(study(), tmp_path / "s.sqlite", executor=DaskExecutor(scheduler="tcp://127.0.0.1:9", connect_timeout=1))
    assert not list(tmp_path.iterdir())


def test_workers_left_behind_by_a_killed_sweep_do_not_hold_the_store(tmp_path):
    f = write_study(tmp_path / "s.toml", _long_study())
    store = tmp_path / "s.sqlite"
    cmd, env = _cli(["sweep", str(f), "--store", str(store), "--workers", "2", "--quiet"])
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    while p.poll() is None and _rows(store) == 0 and time.time() - t0 < 60:
        time.sleep(0.02)
    os.kill(p.pid, signal.SIGKILL)                        # the sweep alone: its workers are still running
    p.wait()
    import fcntl

    fd = os.open(store, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # free at once: the lock died with the sweep
    finally:
        os.close(fd)
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
