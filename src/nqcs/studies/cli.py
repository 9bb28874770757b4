"""``nqcs sweep`` and ``nqcs report STORE``: the command line of studies (wired into :mod:`nqcs.cli`).

Every function returns the exit code: 0 done, 1 the sweep stopped on an error, 2 invalid input
(nothing run, nothing written), 130 interrupted by Ctrl-C (SIGINT), 143 terminated by SIGTERM (in
both cases the workers are ended, what finished is stored, and the same command resumes).
"""
from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from rich.text import Text

__all__ = ["sweep_command", "export_command", "report_store"]


def _red(console, msg):
    console.print(Text(str(msg), style="red"), highlight=False)


def _print_study_errors(console, err):
    console.print(Text(f"invalid study {err.source}:", style="red"))
    for line in err.errors:
        console.print(Text("  - ", style="red") + Text(line), highlight=False)


class _Bar:
    """A rich progress bar: runs done / to do, runs per second, ETA."""

    def __init__(self, console, name, planned):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
            TimeRemainingColumn

        self.prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                             TextColumn("runs, {task.fields[rate]} runs/s, ETA"), TimeRemainingColumn(),
                             TextColumn("elapsed"), TimeElapsedColumn(), console=console, transient=False)
        self.name, self.planned, self.task, self.t0 = name, planned, None, None

    def __call__(self, done, total):
        if self.task is None and total == 0:           # nothing to run: no bar, one line
            self.prog.console.print(Text(f"{self.name}: all {self.planned} planned run(s) are already stored; "
                                         "nothing to run"), highlight=False)
            self.task = False
            return
        if self.task is False:
            return
        if self.task is None:
            self.prog.start()
            self.t0 = time.perf_counter()
            skipped = self.planned - total
            desc = self.name + (f" ({skipped} of {self.planned} stored before)" if skipped else "")
            self.task = self.prog.add_task(desc, total=max(total, 1), completed=done, rate="-")
            if total == 0:
                self.prog.update(self.task, completed=1)
            return
        dt = time.perf_counter() - self.t0
        self.prog.update(self.task, completed=done, rate=f"{done / dt:.1f}" if dt > 0 else "-")

    def stop(self):
        if self.task is not None and self.task is not False:       # (a task id may be 0)
            self.prog.stop()


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the sweep's process as Ctrl-C is: the workers are ended, what finished is kept."""


def _sigterm_handler(pid):
    def handler(signum, frame):
        if os.getpid() != pid:                # a forked worker: end as SIGTERM ends a process
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
            return
        raise Terminated()
    return handler


def sweep_command(args, store, executor, workers, scheduler, quiet, parquet, console, allow_mixed=False) -> int:
    old = None
    try:
        old = signal.signal(signal.SIGTERM, _sigterm_handler(os.getpid()))
    except ValueError:                        # not the main thread: SIGTERM keeps its handler
        pass
    try:
        return _sweep_command(args, store, executor, workers, scheduler, quiet, parquet, console, allow_mixed)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _sweep_command(args, store, executor, workers, scheduler, quiet, parquet, console, allow_mixed) -> int:
    from .executors import ExecutorError, check_scheduler_address, max_local_workers
    from .spec import StudyError
    from .store import StoreError
    from .sweep import plan_study, sweep

    if len(args) != 1:
        _red(console, f"nqcs sweep takes one study file (got {len(args)} arguments: {' '.join(args)}); or "
                      "'nqcs sweep export STORE --parquet OUT'")
        return 2
    if store is None:
        _red(console, "--store: required, missing (the SQLite file the runs are stored in, e.g. --store runs.sqlite)")
        return 2
    if parquet is not None:
        _red(console, "--parquet goes with 'nqcs sweep export STORE --parquet OUT'")
        return 2
    if executor not in ("local", "dask"):
        _red(console, f"--executor {executor!r}: use 'local' or 'dask'")
        return 2
    if workers is not None and workers < 1:
        _red(console, f"--workers {workers}: must be at least 1")
        return 2
    if workers is not None and workers > max_local_workers():
        _red(console, f"--workers {workers}: more worker processes than this machine can run usefully (at most "
                      f"{max_local_workers()}: 4 per core, {os.cpu_count() or 1} cores; default one per core)")
        return 2
    if scheduler is not None and executor != "dask":
        _red(console, "--scheduler is for --executor dask")
        return 2
    if scheduler is not None and workers is not None:
        _red(console, "--workers starts a LocalCluster; with --scheduler the cluster has its own workers: give one")
        return 2
    if scheduler is not None:
        try:
            check_scheduler_address(scheduler)
        except ValueError as err:
            _red(console, f"--scheduler {scheduler!r}: invalid option: {str(err).split(': ', 1)[1]}")
            return 2
    study = Path(args[0])
    try:
        plan = plan_study(study)                 # refused before anything is opened or run
    except StudyError as err:
        _print_study_errors(console, err)
        return 2
    bar = None if quiet else _Bar(console, plan.study.name, len(plan.runs))
    try:
        summary = sweep(plan, store, executor=executor, workers=workers, scheduler=scheduler, progress=bar,
                        allow_mixed=allow_mixed)
    except StudyError as err:
        _print_study_errors(console, err)
        return 2
    except (StoreError, ExecutorError) as err:
        _red(console, err)
        return 2
    except KeyboardInterrupt as err:
        if bar:
            bar.stop()
        how = "terminated (SIGTERM)" if isinstance(err, Terminated) else "interrupted"
        console.print(Text(f"{how}: the workers were stopped; the runs that finished are in {store}; run the same "
                           "command again to resume", style="yellow"))
        return 143 if isinstance(err, Terminated) else 130
    except Exception as err:  # noqa: BLE001 - a full disk, a store removed under us: said, never a traceback
        if bar:
            bar.stop()
        kept = (f"; the runs stored so far are kept in {store} (run the same command again to resume)"
                if Path(store).exists() else "")
        _red(console, f"the sweep stopped: {type(err).__name__}: {err}{kept}")
        return 1
    finally:
        if bar:
            bar.stop()
    st = ", ".join(f"{k} {v}" for k, v in sorted(summary.statuses.items()))
    console.print(Text(f"{summary.study}: {summary.stored} of {summary.planned} planned runs stored in {store} "
                       f"({summary.already_stored} before, {summary.ran} now, {summary.wall_s:.1f} s, "
                       f"{summary.executor}); statuses in the store: {st}"
                       + (f"; {summary.skipped_points} invalid point(s) skipped" if summary.skipped_points else "")
                       + (f"; {summary.duplicates} duplicate run(s) (identical inputs) planned once"
                          if summary.duplicates else "")),
                  highlight=False)
    if not summary.complete:
        _red(console, f"{summary.planned - summary.stored} planned run(s) are not stored; run again to resume")
        return 1
    return 0


def export_command(args, parquet, store_opt, console, force=False) -> int:
    from . import export_parquet
    from .store import StoreError

    if store_opt is not None:
        _red(console, "nqcs sweep export takes the store as its argument: nqcs sweep export STORE --parquet OUT")
        return 2
    if len(args) != 1 or parquet is None:
        _red(console, "usage: nqcs sweep export STORE --parquet OUT.parquet [--force]")
        return 2
    try:
        out = export_parquet(args[0], parquet, force=force)
    except FileExistsError as err:
        _red(console, err)
        return 2
    except StoreError as err:
        _red(console, err)
        return 2
    except ImportError as err:
        _red(console, err)
        return 2
    except OSError as err:
        _red(console, f"--parquet {parquet}: cannot write it ({err.strerror or err})")
        return 2
    console.print(Text(f"wrote {out}"), highlight=False)
    return 0


def report_store(path, console, out=None) -> int:
    from .report import write_study_report
    from .store import StoreError

    try:
        out = write_study_report(path, out)
    except StoreError as err:
        _red(console, err)
        return 2
    except OSError as err:                     # --out in a missing folder, a folder, a read-only place
        _red(console, f"{out if out is not None else path}: cannot write the report ({err.strerror or err})")
        return 2
    console.print(Text(f"wrote {out}"), highlight=False)
    return 0
