"""The front door of studies: ``sweep(study, store, ...)`` and ``load_study(store)``."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["sweep", "load_study", "plan_study", "SweepSummary"]


@dataclass(frozen=True)
class SweepSummary:
    """What one call of :func:`sweep` did.

    ``planned`` runs in the study; ``already_stored`` of them were skipped (resume); ``ran`` now;
    ``stored`` rows of this study's plan in the store afterwards (``complete`` when all of them);
    ``statuses``: the count of each status over the store; ``skipped_points``: points left out by
    ``on_invalid = "skip"``; ``duplicates``: runs of identical inputs (an axis value given twice) planned once.
    """

    study: str
    store: Path
    planned: int
    already_stored: int
    ran: int
    stored: int
    statuses: dict = field(default_factory=dict)
    skipped_points: int = 0
    duplicates: int = 0
    executor: str = ""
    wall_s: float = 0.0

    @property
    def complete(self) -> bool:
        return self.stored == self.planned


def plan_study(study):
    """The plan of a study (a path, a ``LoadedStudy`` or the dict of a study file): every run, nothing run.

    A plan is accepted too (and returned as it is): ``sweep(plan_study(f), ...)`` plans once.
    """
    from .plan import Plan, make_plan
    from .spec import LoadedStudy, load_study_file, parse_study

    if isinstance(study, Plan):
        return study
    if isinstance(study, LoadedStudy):
        loaded = study
    elif isinstance(study, dict):
        loaded = parse_study(study, "study")
    elif isinstance(study, (str, Path)):
        loaded = load_study_file(study)
    else:
        raise TypeError(f"study must be a path to a study file, a dict of its tables or a LoadedStudy; got "
                        f"{type(study).__name__}")
    return make_plan(loaded)


def _chunk_size(n, workers, kind):
    per = 256 if kind == "runs" else 2                   # a masp run is a whole bisection
    return max(1, min(per, math.ceil(n / (4 * max(1, workers)))))


def sweep(study, store, *, executor="local", workers: int | None = None, scheduler: str | None = None,
          progress=None, chunk_size: int | None = None, allow_mixed: bool = False) -> SweepSummary:
    """Run every run of ``study`` that ``store`` does not hold yet; return a :class:`SweepSummary`.

    Parameters
    ----------
    study : path, dict, LoadedStudy or Plan
        A study file (``examples/study_*.toml``; docs/studies.md), its tables as a dict, or its
        :func:`plan_study`.
    store : path
        The SQLite store (created if missing, with its folder). Running the same study again skips
        every stored key: an interrupted sweep resumes where it stopped.
    executor : {"local", "dask"} or Executor
        ``"local"``: a process pool on this machine; ``"dask"``: a ``LocalCluster`` of ``workers``
        processes, or the cluster at ``scheduler`` (``"tcp://host:8786"``).
    workers : int, optional
        Worker processes (default: all cores; at most 4 per core; never more than there are chunks to
        run). Every run runs in a worker, never in this process (``1``: a pool of one).
    progress : callable or bool, optional
        ``progress(done, total)`` after every stored batch (``total``: the runs to do now); ``True``
        shows the progress bar of ``nqcs sweep``.
    chunk_size : int, optional
        Runs per task (default: up to 256, at least four tasks per worker).
    allow_mixed : bool
        A store that holds rows of another plan of the study (another ``[set]``, base scenario, seed,
        kind options or nqcs version: every row records its ``plan_hash``) is refused unless this is
        true; :func:`load_study` then returns the latest plan's rows.

    Every executor stores the same rows (each run's seed is spawned from the study seed). A run
    that fails (diverges, raises) is a row with its ``status`` and ``message``; the sweep goes on.
    Raises :class:`~nqcs.studies.StudyError` for an invalid study and :class:`~nqcs.studies.StoreError`
    for a store that cannot be used (or that holds rows of another plan, unless ``allow_mixed``), both before
    anything runs or is written.
    """
    from contextlib import closing

    from .executors import get_executor
    from .runner import make_chunks, run_chunk, warm_up
    from .store import open_store

    t0 = time.perf_counter()
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValueError(f"chunk_size={chunk_size!r} must be a whole number >= 1")
    plan = plan_study(study)
    ex = get_executor(executor, workers, scheduler)
    bar = None
    if progress is True:
        from rich.console import Console

        from .cli import _Bar

        progress = bar = _Bar(Console(), plan.study.name, len(plan.runs))
    elif progress is False:
        progress = None
    text = _source_text(plan.loaded.source)
    st = open_store(store)
    try:
        st.check_study(plan)                 # a store of another study: refused before anything is written
        st.check_plan(plan, allow_mixed)     # ... or of another plan of this one
        stored = st.keys()
        todo = [r for r in plan.runs if r.key not in stored]
        before = len(plan.runs) - len(todo)
        roles = {c: "param" for r in plan.runs[:1] for c in r.params}
        roles.update({c: "param" for p in plan.points[:1] for c in p.params})
        ran = 0
        if not todo:
            st.record_study(plan, text)
            if progress:
                progress(0, 0)
        else:
            ex.limit(len(todo))              # never more workers than runs (a pool starts all its workers)
            try:
                ex.__enter__()               # a cluster that cannot start: nothing written (a new store removed)
            except BaseException:
                st.discard_if_new()
                raise
            try:
                st.record_study(plan, text)
                if progress:
                    progress(0, len(todo))
                # the first model here: its kernel compiles (or loads) once, into the disk caches the workers
                # load from, and a forked worker starts with the model already built (one step, errors ignored:
                # the run itself runs in a worker)
                warm_up(make_chunks(plan, todo[:1], 1)[0])
                size = chunk_size or _chunk_size(len(todo), ex.workers, plan.study.kind)
                chunks = make_chunks(plan, todo, size)
                # closing: a sweep stopped early (an error, Ctrl-C, SIGTERM) ends the workers it started at once
                with closing(ex.results(run_chunk, chunks, split=_split)) as results:
                    for i, res in results:
                        if isinstance(res, BaseException):       # given up: its runs are rows that say why
                            res = _lost_rows(getattr(res, "item", chunks[i]), res)
                        for row in res:
                            row["plan_hash"] = plan.plan_hash
                        ran += st.insert(res, roles)
                        if progress:
                            progress(ran, len(todo))
            finally:
                ex.__exit__(None, None, None)
        keys = {r.key for r in plan.runs}
        now = st.keys()
        statuses = dict(st.con.execute("SELECT status, COUNT(*) FROM runs GROUP BY status").fetchall())
        return SweepSummary(study=plan.study.name, store=Path(store), planned=len(plan.runs), already_stored=before,
                            ran=ran, stored=len(keys & now), statuses=statuses, skipped_points=len(plan.skipped),
                            duplicates=plan.duplicates,
                            executor=ex.describe(), wall_s=time.perf_counter() - t0)
    finally:
        st.close()
        if bar is not None:
            bar.stop()


def _split(chunk):
    """A chunk whose worker died, as one chunk per run (so that one culprit is given up alone)."""
    if len(chunk["runs"]) <= 1:
        return [chunk]
    return [{"context": chunk["context"], "points": {r["point"]: chunk["points"][r["point"]]}, "runs": [r]}
            for r in chunk["runs"]]


def _lost_rows(chunk, err):
    import json

    rows = []
    for r in chunk["runs"]:
        row = {"key": r["key"], "run": r["run"], "point": r["point"], "replicate": r["replicate"],
               "seed": json.dumps({"entropy": r["seed"][0], "spawn_key": list(r["seed"][1])}, separators=(",", ":")),
               "status": "error", "message": f"{type(err).__name__}: {err}", "nqcs_version": chunk["context"]["version"]}
        row.update(r["params"])
        rows.append(row)
    return rows


def _source_text(source):
    try:
        return Path(source).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError, ValueError):
        return None


def load_study(path, plans: str = "latest"):
    """The stored runs of a study store as a pandas DataFrame, one row per run.

    Columns: ``key``, ``point``, ``replicate``, ``seed``, ``status``, ``message``, ``warnings``, one column per
    axis (named by its path), ``final_tracking_error``, ``max_tracking_error``, ``wall_s`` and per network and
    node the counts (``transmissions[arm1]``, ``samples[arm1.q11]``, ...; docs/studies.md). ``df.attrs``
    holds the column roles and the study files run against the store. Reading never changes the store.

    ``plans = "latest"`` (default): the rows of the latest sweep's plan (``plan_hash``) only; a store mixed
    with ``allow_mixed`` holds others (``df.attrs["other_plan_runs"]`` counts them; ``plans = "all"`` reads them).
    """
    from .store import read_frame

    return read_frame(path, plans)
