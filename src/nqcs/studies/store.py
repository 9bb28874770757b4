"""The study store: one SQLite file (WAL mode), one row per run keyed by its content hash.

Tables (docs/studies.md has the whole schema):

* ``meta(key, value)``: ``format = "nqcs-study-store"``, ``format_version``, the study's name.
* ``studies``: one row per time a study file was run against the store (its spec hash, its plan
  hash and fixed part, the file's text, the resolved base scenario, the planned count, the nqcs
  version, when).
* ``runs``: ``key`` (PRIMARY KEY), ``plan_hash`` (the plan the run belongs to: :func:`nqcs.studies.plan.fixed_part`)
  and the columns of :data:`nqcs.studies.runner.BASE_COLUMNS`, plus one column per axis and per
  network/node metric, added as they first appear.

A store holds the rows of one plan: a sweep whose plan hash differs from the stored rows' (another
``[set]``, base scenario, seed, kind options or nqcs version) is refused unless it is told to mix them
(``allow_mixed``); :func:`read_frame` returns the latest plan's rows unless asked for all. Format version 1
(before plan hashes) is read, never written to.
* ``columns(name, role)``: what each added column is (``param``, ``metric``, ``masp``).

Guarantees: only the process running the sweep writes (it holds an exclusive ``flock`` on the
file for as long as it runs); rows are inserted in batches, each batch in one transaction
(``BEGIN IMMEDIATE ... COMMIT``, ``synchronous = FULL``), so a run is stored whole or not at all
and a kill -9 loses at most the batch being written. A file that is not a store of this
format (corrupt, foreign), is marked read-only or is locked by another process raises
:class:`StoreError` naming the file before anything in it is changed.
"""
from __future__ import annotations

import json
import os
import sqlite3
import stat
import time
from pathlib import Path

__all__ = ["Store", "StoreError", "open_store", "read_frame", "FORMAT", "FORMAT_VERSION"]

FORMAT = "nqcs-study-store"
FORMAT_VERSION = 2
#: Format versions this nqcs reads (it writes only :data:`FORMAT_VERSION`).
READABLE_VERSIONS = ("1", "2")
_HEADER = b"SQLite format 3\x00"

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE studies (id INTEGER PRIMARY KEY AUTOINCREMENT, spec_hash TEXT NOT NULL, name TEXT NOT NULL,
                      kind TEXT NOT NULL, source TEXT, spec TEXT NOT NULL, base TEXT NOT NULL, axes TEXT NOT NULL,
                      planned INTEGER NOT NULL, nqcs_version TEXT NOT NULL, started REAL NOT NULL,
                      plan_hash TEXT, fixed TEXT);
CREATE TABLE columns (name TEXT PRIMARY KEY, role TEXT NOT NULL);
CREATE TABLE runs (key TEXT PRIMARY KEY, plan_hash TEXT, run INTEGER, point INTEGER, replicate INTEGER, seed TEXT,
                   status TEXT NOT NULL, message TEXT, warnings TEXT, engine TEXT, nqcs_version TEXT,
                   model_hash TEXT, wall_s REAL, final_tracking_error REAL, max_tracking_error REAL,
                   stored_at REAL);
"""
_FIXED = ("key", "plan_hash", "run", "point", "replicate", "seed", "status", "message", "warnings", "engine",
          "nqcs_version", "model_hash", "wall_s", "final_tracking_error", "max_tracking_error", "stored_at")


class StoreError(ValueError):
    """A store that cannot be used; the message names the file and the problem. Nothing was changed."""


#: The lock file descriptors of this process's open stores; a forked worker closes its copies at once, so that
#: the lock ends with the sweep's own process (a worker left behind after a kill -9 does not hold it).
_LOCK_FDS: set = set()


def _close_lock_copies():
    for fd in list(_LOCK_FDS):
        try:
            os.close(fd)
        except OSError:
            pass
    _LOCK_FDS.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_close_lock_copies)


def _q(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _check_file(path: Path, *, write: bool):
    """Refuse what is not ours before SQLite touches it: not a file, read-only, not SQLite."""
    if path.exists() and not path.is_file():
        raise StoreError(f"{path}: not a file (a study store is one SQLite file)")
    if not path.exists():
        if not write:
            raise StoreError(f"{path}: no such file (a study store is the SQLite file nqcs sweep --store writes)")
        parent = path.parent
        if parent.exists() and not parent.is_dir():
            raise StoreError(f"{path}: {parent} is not a folder")
        if parent.exists() and not os.access(parent, os.W_OK):
            raise StoreError(f"{path}: cannot create the store, the folder {parent} is not writable")
        return False                      # a missing folder: open_store creates it (as nqcs run --out does)
    if path.stat().st_size == 0:
        if write:
            _writable(path)
        return False
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as err:
        raise StoreError(f"{path}: cannot read it ({err.strerror})") from None
    if head != _HEADER:
        if not write:
            raise StoreError(f"{path}: not an nqcs study store: not an SQLite database (corrupt, or another kind of "
                             f"file; its first bytes are {head[:16]!r}); give the .sqlite file of nqcs sweep --store")
        raise StoreError(f"{path}: not an SQLite database (corrupt, or another kind of file): its first bytes are "
                         f"{head[:16]!r}; nqcs sweep writes its runs to a store of its own, give another file")
    if write:
        _writable(path)
    return True


def _writable(path):
    mode = path.stat().st_mode
    if not mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH) or not os.access(path, os.W_OK):
        raise StoreError(f"{path}: the store is read-only (mode {stat.filemode(mode)}); nqcs will not write to "
                         "it: make it writable (chmod u+w) or give another file")
    if not os.access(path.parent, os.W_OK):
        raise StoreError(f"{path}: the folder {path.parent} is not writable (SQLite's WAL mode writes "
                         f"{path.name}-wal and -shm beside the store)")


def _verify(con, path: Path, write: bool = True):
    """A store of this format, undamaged; StoreError otherwise (naming the file and what was found)."""
    try:
        ok = con.execute("PRAGMA quick_check").fetchone()
        tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    except sqlite3.DatabaseError as err:
        if _locked(err):
            raise StoreError(f"{path}: locked by another process (it holds an exclusive lock); try again when it "
                             "has finished") from None
        raise StoreError(f"{path}: a damaged SQLite file ({err})") from None
    if ok is None or ok[0] != "ok":
        raise StoreError(f"{path}: a damaged SQLite file (quick_check: {ok[0] if ok else 'no answer'})")
    if not tables:
        return None
    if "meta" not in tables:
        raise StoreError(f"{path}: an SQLite database, but not an nqcs study store (its tables: "
                         f"{', '.join(sorted(tables))}); give another file")
    try:
        meta = dict(con.execute("SELECT key, value FROM meta"))
    except sqlite3.DatabaseError as err:
        raise StoreError(f"{path}: an SQLite database, but not an nqcs study store (meta: {err})") from None
    if meta.get("format") != FORMAT:
        raise StoreError(f"{path}: an SQLite database, but not an nqcs study store (meta.format = "
                         f"{meta.get('format')!r}); give another file")
    fv = meta.get("format_version")
    if fv not in READABLE_VERSIONS:
        raise StoreError(f"{path}: a study store of format version {fv!r}; this nqcs reads versions "
                         f"{', '.join(READABLE_VERSIONS)} (a newer nqcs wrote it?)")
    if write and fv != str(FORMAT_VERSION):
        raise StoreError(f"{path}: a study store of format version {fv} (an older nqcs), whose rows record no plan "
                         f"hash, so a sweep cannot tell whether they belong to this study's plan; nqcs reads it "
                         f"(load_study, nqcs report) but writes only version {FORMAT_VERSION}: sweep into a new store "
                         "(--store new.sqlite)")
    missing = {"runs", "studies", "columns"} - tables
    if missing:
        raise StoreError(f"{path}: a damaged study store (missing tables: {', '.join(sorted(missing))})")
    return meta


def _locked(err) -> bool:
    return isinstance(err, sqlite3.OperationalError) and ("locked" in str(err) or "busy" in str(err))


class Store:
    """A study store open for writing by this process (use :func:`open_store`; close it, or use ``with``)."""

    def __init__(self, path: Path, con, lock_fd, created: bool = False):
        self.path = path
        self.con = con
        self.created = created
        self._lock_fd = lock_fd
        if lock_fd is not None:
            _LOCK_FDS.add(lock_fd)
        self._cols = {r[1] for r in con.execute("PRAGMA table_info(runs)")}

    # -- what is stored --------------------------------------------------------------------
    def keys(self) -> set:
        return {r[0] for r in self.con.execute("SELECT key FROM runs")}

    def count(self) -> int:
        return self.con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]

    def plans(self) -> dict:
        """plan hash -> the number of stored rows of that plan."""
        return dict(self.con.execute("SELECT plan_hash, COUNT(*) FROM runs GROUP BY plan_hash").fetchall())

    def check_plan(self, plan, allow_mixed: bool = False):
        """StoreError when the store holds rows of another plan of the study (unless ``allow_mixed``)."""
        from .plan import fixed_diff

        others = {h: n for h, n in self.plans().items() if h != plan.plan_hash}
        if not others or allow_mixed:
            return
        n = sum(others.values())
        row = self.con.execute(
            f"SELECT fixed FROM studies WHERE plan_hash IN ({', '.join('?' * len(others))}) ORDER BY id DESC LIMIT 1",
            [h or "" for h in others]).fetchone()
        what = ""
        if row is not None and row[0]:
            diff = fixed_diff(json.loads(row[0]), plan.fixed)
            if diff:
                what = f" (they differ at {', '.join(diff)})"
        raise StoreError(f"{self.path}: holds {n} run(s) of another plan of study {plan.study.name!r}: another base "
                         f"scenario, [set], seed, kind options or nqcs version{what}; their rows would mix with this "
                         "plan's in one table (the same parameter columns, other inputs). Sweep into another store "
                         "(--store other.sqlite), or mix them knowingly (--allow-mixed; load_study and nqcs report "
                         "then show the latest plan's runs)")

    def study_name(self):
        r = self.con.execute("SELECT value FROM meta WHERE key = 'study'").fetchone()
        return r[0] if r else None

    # -- writing ---------------------------------------------------------------------------
    def check_study(self, plan):
        """StoreError when the store holds the runs of another study (by name)."""
        name = self.study_name()
        if name is not None and name != plan.study.name:
            raise StoreError(f"{self.path}: holds the runs of study {name!r}, not {plan.study.name!r}; give another "
                             "store (or keep the study's name)")

    def discard_if_new(self):
        """Remove the store when this process created it and nothing was stored (a sweep that could not start)."""
        if self.created and self.count() == 0:
            self.close()
            for suffix in ("", "-wal", "-shm", "-journal"):
                try:
                    os.unlink(f"{self.path}{suffix}")
                except OSError:
                    pass

    def record_study(self, plan, text: str | None):
        """Claim the store for this study (its name) and record this run of the study file."""
        st = plan.study
        self.check_study(plan)
        name = self.study_name()
        with self._tx():
            if name is None:
                self.con.execute("INSERT OR REPLACE INTO meta VALUES ('study', ?)", (st.name,))
            self.con.execute(
                "INSERT INTO studies (spec_hash, name, kind, source, spec, base, axes, planned, nqcs_version, started,"
                " plan_hash, fixed) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (plan.spec_hash, st.name, st.kind, plan.loaded.source,
                 json.dumps({"study": st.model_dump(mode="json"), "text": text}),
                 json.dumps(plan.base_resolved, default=list), json.dumps(plan.axes), len(plan.runs), plan.version,
                 time.time(), plan.plan_hash, json.dumps(plan.fixed, default=list)))

    def insert(self, rows: list[dict], roles: dict | None = None) -> int:
        """Store rows (one transaction: all of them or none); rows whose key is stored are left as they are."""
        if not rows:
            return 0
        now = time.time()
        roles = roles or {}
        with self._tx():
            for row in rows:
                for c in row:
                    if c not in self._cols:
                        self.con.execute(f"ALTER TABLE runs ADD COLUMN {_q(c)}")
                        self.con.execute("INSERT OR IGNORE INTO columns VALUES (?, ?)", (c, roles.get(c, _role(c))))
                        self._cols.add(c)
            n = 0
            for row in rows:
                cols = list(row) + ["stored_at"]
                cur = self.con.execute(f"INSERT OR IGNORE INTO runs ({', '.join(map(_q, cols))}) VALUES "
                                       f"({', '.join('?' * len(cols))})", [row[c] for c in cols[:-1]] + [now])
                n += cur.rowcount
        return n

    def _tx(self):
        store = self

        class _T:
            def __enter__(self):
                try:
                    store.con.execute("BEGIN IMMEDIATE")
                except sqlite3.OperationalError as err:
                    if _locked(err):
                        raise StoreError(f"{store.path}: locked by another process (a transaction is open on it); "
                                         "try again when it has finished") from None
                    raise

            def __exit__(self, typ, val, tb):
                if typ is None:
                    store.con.execute("COMMIT")
                else:
                    store.con.execute("ROLLBACK")
                return False

        return _T()

    def close(self):
        if self.con is None:
            return
        try:
            self.con.close()
            self.con = None
        finally:
            if self._lock_fd is not None:
                _LOCK_FDS.discard(self._lock_fd)
                os.close(self._lock_fd)          # releases the flock
                self._lock_fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _role(c: str) -> str:
    if c.startswith("masp_"):
        return "masp"
    if "." in c.split("[", 1)[0] or c.split("[", 1)[0] in ("name", "description"):
        return "param"
    return "metric"


def open_store(path, *, timeout: float = 2.0) -> Store:
    """Open (or create) a store for writing; :class:`StoreError` when it cannot be used, nothing changed then."""
    import fcntl

    path = Path(path)
    existed = path.exists()
    exists = _check_file(path, write=True)
    if not path.parent.exists():
        try:
            path.parent.mkdir(parents=True)
        except OSError as err:
            raise StoreError(f"{path}: cannot create the folder {path.parent} ({err.strerror or err})") from None
    fd = None
    if exists:
        # one sweep at a time: an advisory lock of our own, released when the process ends (even by kill -9)
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise StoreError(f"{path}: locked: another nqcs sweep is writing to this store now; wait for it to "
                             "finish (or stop it) and run again to resume") from None
    try:
        con = sqlite3.connect(str(path), timeout=timeout, isolation_level=None, check_same_thread=False)
    except sqlite3.Error as err:
        if fd is not None:
            os.close(fd)
        raise StoreError(f"{path}: cannot open it ({err})") from None
    try:
        meta = _verify(con, path) if exists else None
        if meta is None:
            if exists and con.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0]:
                raise StoreError(f"{path}: an SQLite database, but not an nqcs study store; give another file")
            try:
                con.execute("PRAGMA journal_mode = WAL")
                # the schema and the format in one transaction: a kill leaves an empty file or a whole store
                con.executescript("BEGIN IMMEDIATE;" + _SCHEMA + f"INSERT INTO meta VALUES ('format', '{FORMAT}'), "
                                  f"('format_version', '{FORMAT_VERSION}'), ('created', '{time.time()!r}');COMMIT;")
            except sqlite3.OperationalError as err:
                if _locked(err):
                    raise StoreError(f"{path}: locked by another process; try again when it has finished") from None
                raise
            if fd is None:
                fd = os.open(path, os.O_RDONLY)
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:
            mode = con.execute("PRAGMA journal_mode").fetchone()[0]
            if mode != "wal":
                try:
                    con.execute("PRAGMA journal_mode = WAL")
                except sqlite3.OperationalError as err:
                    if _locked(err):
                        raise StoreError(f"{path}: locked by another process; try again when it has finished") \
                            from None
                    raise
        con.execute("PRAGMA synchronous = FULL")       # a committed batch survives a power cut too
        return Store(path, con, fd, created=not existed)
    except BaseException:
        con.close()
        if fd is not None:
            os.close(fd)
        raise


def read_frame(path, plans: str = "latest"):
    """The stored runs of a store as a pandas DataFrame (read-only; StoreError when it is not a store).

    ``plans = "latest"``: the rows of the plan of the latest sweep only (a store mixed with ``allow_mixed``
    holds others: ``df.attrs["other_plan_runs"]`` counts them); ``"all"``: every row.
    """
    import pandas as pd

    if plans not in ("latest", "all"):
        raise ValueError(f"plans={plans!r}: 'latest' or 'all'")
    path = Path(path)
    _check_file(path, write=False)
    con = _connect_ro(path)
    try:
        meta = _verify(con, path, write=False)
        if meta is None:
            raise StoreError(f"{path}: an empty SQLite file, not an nqcs study store")
        cur = con.execute("SELECT * FROM runs ORDER BY point, replicate, key")
        cols = [d[0] for d in cur.description]
        df = pd.DataFrame(cur.fetchall(), columns=cols)
        roles = dict(con.execute("SELECT name, role FROM columns"))
        studies = [dict(zip([d[0] for d in c.description], r)) for c in [con.execute(
            "SELECT * FROM studies ORDER BY id")] for r in c.fetchall()]
    except sqlite3.DatabaseError as err:
        raise StoreError(f"{path}: cannot read the store ({err})") from None
    finally:
        con.close()
    latest = studies[-1].get("plan_hash") if studies else None
    other = 0
    if plans == "latest" and latest and "plan_hash" in df.columns:
        keep = (df["plan_hash"] == latest).to_numpy()
        other = int((~keep).sum())
        if other:
            df = df[keep].reset_index(drop=True)
    df.attrs["columns"] = roles
    df.attrs["studies"] = studies
    df.attrs["plan_hash"] = latest
    df.attrs["other_plan_runs"] = other
    df.attrs["study"] = meta.get("study")
    return df


def _connect_ro(path: Path):
    """A read-only connection (``mode=ro``): reading never changes the file."""
    from urllib.parse import quote

    real = path.resolve()
    try:
        con = sqlite3.connect(f"file:{quote(str(real))}?mode=ro", uri=True, timeout=5.0)
    except sqlite3.Error as err:
        raise StoreError(f"{path}: cannot open it ({err})") from None
    try:
        con.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
    except sqlite3.OperationalError as err:
        # a WAL store in a folder this process cannot write (read-only media, an archive): SQLite cannot make
        # its -shm file. With no -wal beside it nothing can be writing it, so it is read as immutable.
        wal = Path(f"{real}-wal")
        if "readonly" not in str(err).replace(" ", "") or (wal.exists() and wal.stat().st_size > 0):
            return con                          # locked, damaged, ...: _verify says which
        con.close()
        con = sqlite3.connect(f"file:{quote(str(real))}?mode=ro&immutable=1", uri=True, timeout=5.0)
    except sqlite3.DatabaseError:
        pass                                    # _verify names what is wrong with the file
    return con
