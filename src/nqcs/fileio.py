"""Writing files so that a failure never leaves a truncated one: write beside, then rename.

Every file nqcs writes for a user (results, JSON documents, reports, figures) goes through
:func:`atomic_write`: the content is written to a temporary file in the same folder and moved
over the target with ``os.replace``, which is atomic on POSIX and Windows. A full disk, a size
limit or an interrupt while writing leaves the old file as it was (or no file), never half of a
new one. The file gets the permissions a plain ``open(path, "w")`` would give it: those of the
file it replaces, or ``0o666`` less the umask for a new one (``mkstemp`` alone would leave 0600).

JSON documents (:func:`write_json`, :func:`dumps_json`) are standard JSON: a NaN or infinite
number is written as ``null`` (``JSON.parse`` and most readers refuse ``NaN``), numpy scalars and
arrays as numbers and lists.
"""
from __future__ import annotations

import json
import math
import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_write", "write_text", "write_json", "dumps_json", "save_figure"]


def _umask() -> int:
    """The process's umask, read without changing it where the system says it (Linux), else set and restored."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path: Path) -> int:
    """The mode ``open(path, 'w')`` would leave: the existing file's, or 0o666 less the umask."""
    try:
        st = os.stat(path)
        if stat.S_ISREG(st.st_mode):
            return stat.S_IMODE(st.st_mode)
    except OSError:
        pass
    return 0o666 & ~_umask()


@contextmanager
def atomic_write(path, mode: str = "wb"):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``, on failure it vanishes."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, _mode_for(path))
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_text(path, text: str) -> Path:
    """``Path(path).write_text(text)``, atomically (UTF-8)."""
    with atomic_write(path, "w") as f:
        f.write(text)
    return Path(path)


def _plain(obj, default):
    """``obj`` as plain JSON types: non-finite floats become ``None``, numpy values Python ones."""
    if obj is None or isinstance(obj, (str, bool, int)):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else str(k): _plain(v, default) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, default) for v in obj]
    try:
        import numpy as np
    except ImportError:  # pragma: no cover - numpy is a dependency
        np = None
    if np is not None:
        if isinstance(obj, np.bool_):
            return bool(obj)
        if isinstance(obj, np.integer):
            return int(obj)
        if isinstance(obj, np.floating):
            return _plain(float(obj), default)
        if isinstance(obj, np.ndarray):
            return _plain(obj.tolist(), default)
    if default is None:
        raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")
    return _plain(default(obj), default)


def dumps_json(doc, *, default=None, **kw) -> str:
    """``json.dumps`` that writes standard JSON: NaN and infinities as ``null``, never a bare ``NaN``."""
    kw.setdefault("indent", 2)
    return json.dumps(_plain(doc, default), allow_nan=False, **kw)


def write_json(path, doc, **kw) -> Path:
    """``doc`` as indented, standard JSON (NaN/inf as ``null``: :func:`dumps_json`), atomically."""
    return write_text(path, dumps_json(doc, **kw))


def save_figure(fig, path, **kw) -> Path:
    """``fig.savefig(path, ...)``, atomically (the format from the suffix of ``path``, as savefig would)."""
    path = Path(path)
    kw.setdefault("format", path.suffix[1:].lower() or "png")
    with atomic_write(path) as f:
        fig.savefig(f, **kw)
    return path
