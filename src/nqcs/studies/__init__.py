"""Studies: many runs of one scenario, described in a TOML file, stored in SQLite, resumable.

* :mod:`.spec`: the study file (a base scenario, grid / zip / random axes, replicates, ``kind``).
* :mod:`.plan`: the axes expanded into runs, every point validated, a seed and a content key per run.
* :mod:`.runner`: what a worker does with a chunk of runs (a pure function of the chunk).
* :mod:`.masp`: ``kind = "masp"``: the empirical largest ``T_i`` per point; Theorem 1's certified curve.
* :mod:`.executors`: where chunks run (``local`` processes, ``dask``).
* :mod:`.store`: the SQLite store (WAL, one row per run keyed by its content hash).
* :mod:`.report`: the store's HTML report (``runs.sqlite`` -> ``runs.html``).

Front doors: :func:`sweep` (``nqcs sweep``) and :func:`load_study`; see docs/studies.md.
"""
from .sweep import SweepSummary, load_study, plan_study, sweep

# the rest on first use: `import nqcs` stays quick (pydantic, sqlite and dask load when a study does)
_LAZY = {"DaskExecutor": "executors", "Executor": "executors", "ExecutorError": "executors",
         "LocalExecutor": "executors", "LoadedStudy": "spec", "Study": "spec", "StudyError": "spec",
         "load_study_file": "spec", "parse_study": "spec", "StoreError": "store"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["sweep", "load_study", "plan_study", "SweepSummary", "Study", "LoadedStudy", "StudyError", "StoreError",
           "load_study_file", "parse_study", "Executor", "LocalExecutor", "DaskExecutor", "ExecutorError",
           "export_parquet", "write_study_report"]


def export_parquet(store, out, *, force: bool = False):
    """Write every stored run of ``store`` (every plan, with its ``plan_hash`` column) to a parquet file; returns
    the path. Needs pyarrow (the ``[dask]`` extra).

    Never writes over the store itself (:class:`StoreError`, whatever the spelling of the path); an existing
    ``out`` is replaced only with ``force=True`` (:class:`FileExistsError` otherwise). The file is written
    atomically: a failed export leaves ``out`` as it was.
    """
    import os
    from pathlib import Path

    from ..fileio import atomic_write
    from .store import StoreError

    store, out = Path(store), Path(out)
    # the store's files under the name it is given and under its real one (a symlink's -wal is not the store's)
    own = [Path(f"{base}{sfx}") for base in {store, store.resolve()} for sfx in ("", "-wal", "-shm", "-journal")]
    if any(out.resolve() == f.resolve() or (out.exists() and f.exists() and os.path.samefile(out, f)) for f in own):
        raise StoreError(f"--parquet {out}: that is the study store {store} itself (or one of its files); the "
                         "export would overwrite the study. Give another file, e.g. --parquet "
                         f"{store.with_suffix('.parquet')}")
    if out.exists() and not force:
        raise FileExistsError(f"--parquet {out}: the file exists; nqcs sweep export does not write over a file "
                              "unless told to (--force; in Python force=True)")
    try:
        import pyarrow  # noqa: F401
    except ImportError as err:
        raise ImportError(f"export to parquet needs pyarrow: pip install 'nqcs[dask]' ({err})") from None
    df = load_study(store, plans="all")
    df.attrs = {}                       # parquet keeps columns; the roles are in the store
    for c in df.columns:                # a column of mixed kinds (a choice of numbers and names) as text
        kinds = {type(v) for v in df[c] if v is not None}
        if df[c].dtype == object and len(kinds - {int, float}) and len(kinds) > 1:
            df[c] = [None if v is None else str(v) for v in df[c]]
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(out) as f:
        df.to_parquet(f, index=False)
    return out


def write_study_report(store, out=None):
    """The HTML report of a store (``<store stem>.html`` beside it by default); see :mod:`nqcs.studies.report`."""
    from .report import write_study_report as _w

    return _w(store, out)
