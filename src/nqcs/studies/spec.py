"""Study files: a base scenario, the axes that vary it, and how many runs each point gets.

A study file is TOML (``examples/study_*.toml``)::

    name = "rr-T-delta"
    kind = "runs"                      # or "masp": the empirical largest T_i at every point
    seed = 0                           # the study seed; every run's seed is spawned from it
    replicates = 3                     # runs per point, each with its own spawned seed
    base = "paper_fig1_rr.toml"        # a scenario file (relative to this file), or an inline [base] table

    [set]                              # fixed changes to the base scenario
    "simulation.horizon" = 23.0

    [grid]                             # crossed: every combination of these values
    "networks[*].timing.interval_max" = { linspace = [0.005, 0.03, 6] }
    "networks[*].timing.delay_max" = [0.0, 0.001, 0.002]

    [[zip]]                            # advanced together (equal lengths), crossed with the grid
    "networks[0].trigger.rho_fraction" = [0.1, 0.5]
    "networks[1].trigger.rho_fraction" = [0.1, 0.5]

    [random]                           # drawn for every run from that run's own seed
    "initial.xp0" = { normal = { mean = [0.5, 0.0, -0.5, 0.0], std = 0.1 } }

A *path* names a field of the scenario the way errors name it: tables by their key, list
entries by ``[k]``; ``[*]`` stands for every entry (``networks[*]``: each network). An axis
is a list of values, ``{ linspace = [start, stop, n] }`` or ``{ logspace = [start, stop, n] }``
(``n`` values from ``start`` to ``stop`` with a constant ratio: the end points themselves,
as ``numpy.geomspace``, not their exponents). A random axis is ``{ normal = { mean, std } }``,
``{ uniform = { low, high } }`` (scalars or lists as long as the field) or ``{ choice = [...] }``.

Errors name the field path and the value (``grid."networks[0].timing.interval_max".linspace[2]
= 0: ...``) and are all reported in one :class:`StudyError`; nothing runs for an invalid file.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError

from ..errors import ProblemsError

__all__ = ["Study", "StudyError", "MaspSpec", "parse_path", "format_path", "load_study_file", "parse_study",
           "axis_length", "axis_values", "MAX_RUNS"]

#: The most runs a study may plan unless its file raises ``max_runs``.
MAX_RUNS = 100_000


class StudyError(ProblemsError):
    """An invalid study file; ``errors`` lists ``"path: problem"`` strings, one per problem."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MaspSpec(_M):
    """The empirical MASP of a ``kind = "masp"`` study: the criterion of :func:`nqcs.design.checks.empirical_masp`.

    At every point the sampling bounds of ``networks`` are scaled together, ``T_i = s T_i(point)``
    (``interval_max``, and ``interval``/``interval_min`` where given), and ``s`` is bisected for the
    largest value at which the run still *tracks*: it succeeds and ``max |eta|`` over the last
    ``window`` time units stays at or below ``track_tol``.
    """

    networks: list[str] | None = Field(None, min_length=1, description="names of the networks scaled (default all)")
    track_tol: float = Field(1.0, gt=0, allow_inf_nan=False)
    window: float = Field(5.0, gt=0, allow_inf_nan=False)
    s_hi: float = Field(16.0, gt=1, allow_inf_nan=False)
    rel_tol: float = Field(0.02, gt=0, lt=1)
    max_iter: StrictInt = Field(12, ge=1, le=60)
    certified: Literal["auto", "none"] = Field(
        "auto", description="auto: Theorem 1's certified curve where nqcs knows the constants (the robot arms)")


class Study(_M):
    name: str = Field(min_length=1)
    description: str = ""
    kind: Literal["runs", "masp"] = "runs"
    seed: StrictInt = Field(0, ge=0)
    replicates: StrictInt = Field(1, ge=1)
    seeds: Literal["common", "independent"] = Field(
        "common", description="common: replicate r has the same seed at every point; independent: its own")
    on_invalid: Literal["refuse", "skip"] = "refuse"
    max_runs: StrictInt = Field(MAX_RUNS, ge=1)
    base: Union[str, dict[str, Any]]
    set: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, Any] = Field(default_factory=dict)
    zip: list[dict[str, Any]] = Field(default_factory=list)
    random: dict[str, Any] = Field(default_factory=dict)
    masp: MaspSpec | None = None


# -- paths -----------------------------------------------------------------------------------
_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[(?:\d+|\*)\])*)")


def parse_path(path: str) -> tuple:
    """``"networks[*].timing.delay_max"`` -> ``("networks", "*", "timing", "delay_max")``; ValueError if malformed."""
    if not isinstance(path, str) or not path:
        raise ValueError("a path is a non-empty string like 'networks[0].timing.interval_max'")
    out = []
    for seg in path.split("."):
        m = _PART.fullmatch(seg)
        if m is None:
            raise ValueError(f"'{seg}' is not a key (letters, digits, _) with optional [index] or [*]")
        out.append(m.group(1))
        for idx in re.findall(r"\[(\d+|\*)\]", m.group(2)):
            out.append("*" if idx == "*" else int(idx))
    return tuple(out)


def format_path(parts) -> str:
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) or p == "*" else ("." if out else "") + str(p)
    return out


def expand(doc, parts, where=()):
    """Every concrete path that ``parts`` (with ``*``) names in ``doc``; ValueError naming the missing piece.

    The last key may be absent from its table (a field left at its default); every table and
    list on the way must exist.
    """
    if not parts:
        return [tuple(where)]
    head, rest = parts[0], parts[1:]
    if head == "*" or isinstance(head, int):
        if not isinstance(doc, list):
            raise ValueError(f"{format_path(where) or '(top level)'} is not a list (it is {type(doc).__name__}), "
                             f"so [{head}] names nothing")
        idx = range(len(doc)) if head == "*" else [head]
        if head != "*" and head >= len(doc):
            raise ValueError(f"{format_path(where)} has {len(doc)} entries, so [{head}] names nothing")
        if head == "*" and not doc:
            raise ValueError(f"{format_path(where)} is empty, so [*] names nothing")
        return [p for k in idx for p in expand(doc[k], rest, where + (k,))]
    if not isinstance(doc, dict):
        raise ValueError(f"{format_path(where) or '(top level)'} is a {type(doc).__name__}, not a table, so "
                         f"'{head}' names nothing")
    if head not in doc:
        if rest:
            raise ValueError(f"{format_path(where + (head,))} is not in the base scenario, so "
                             f"{format_path(where + parts)} names nothing")
        return [tuple(where) + (head,)]
    return expand(doc[head], rest, where + (head,))


def assign(doc, path, value):
    """A copy of ``doc`` with ``path`` set to ``value``; only the tables and lists on the path are copied."""
    if not path:
        return value
    head = path[0]
    if isinstance(doc, list):
        new = list(doc)
        new[head] = assign(doc[head], path[1:], value)
        return new
    new = dict(doc)
    new[head] = assign(doc.get(head), path[1:], value) if len(path) > 1 else value
    return new


def lookup(doc, path, default=None):
    for p in path:
        try:
            doc = doc[p]
        except (KeyError, IndexError, TypeError):
            return default
    return doc


# -- axes ------------------------------------------------------------------------------------
def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _range_problems(where, kind, v) -> list[str]:
    if not (isinstance(v, list) and len(v) == 3):
        return [f"{where}.{kind} = {_short(v)}: expected [start, stop, n]"]
    out = []
    a, b, n = v
    for k, x in ((0, a), (1, b)):
        if not _is_num(x) or not math.isfinite(x):
            out.append(f"{where}.{kind}[{k}] = {_short(x)}: must be a finite number")
        elif kind == "logspace" and x <= 0:
            out.append(f"{where}.{kind}[{k}] = {_short(x)}: must be positive (logspace: n values with a constant "
                       "ratio between the end points)")
    if isinstance(n, bool) or not isinstance(n, int):
        out.append(f"{where}.{kind}[2] = {_short(n)}: the number of values must be a whole number")
    elif n < 1:
        out.append(f"{where}.{kind}[2] = {n}: an empty axis (0 values) plans no runs; give n >= 1")
    return out


def axis_problems(where: str, axis) -> list[str]:
    """What is wrong with one grid/zip axis (``where`` names it); empty when it is fine."""
    if isinstance(axis, list):
        if not axis:
            return [f"{where} = []: an empty axis plans no runs; give at least one value"]
        return []
    if isinstance(axis, dict):
        keys = set(axis)
        if len(keys) != 1 or not keys <= {"linspace", "logspace", "values"}:
            return [f"{where} = {_short(axis)}: expected a list of values, {{ linspace = [start, stop, n] }} or "
                    "{ logspace = [start, stop, n] }"]
        (kind, v), = axis.items()
        if kind == "values":
            return axis_problems(where + ".values", v)
        return _range_problems(where, kind, v)
    return [f"{where} = {_short(axis)}: expected a list of values, {{ linspace = [start, stop, n] }} or "
            "{ logspace = [start, stop, n] }"]


def axis_length(axis) -> int:
    """The number of values of a valid axis, without making them (an axis of 10^6 points costs nothing)."""
    if isinstance(axis, list):
        return len(axis)
    (kind, v), = axis.items()
    return len(v) if kind == "values" else int(v[2])


def axis_values(axis) -> list:
    """The values of a valid axis (plain Python numbers: the same floats on every machine)."""
    import numpy as np

    if isinstance(axis, list):
        return list(axis)
    (kind, v), = axis.items()
    if kind == "values":
        return list(v)
    a, b, n = float(v[0]), float(v[1]), int(v[2])
    vals = np.linspace(a, b, n) if kind == "linspace" else np.geomspace(a, b, n)
    out = [float(x) for x in vals]
    if n >= 1:
        out[0] = a                       # the end points exactly as written
        out[-1] = b if n > 1 else a
    return out


_DISTS = {"normal": ("mean", "std"), "uniform": ("low", "high")}


def random_problems(where: str, spec) -> list[str]:
    if not (isinstance(spec, dict) and len(spec) == 1 and set(spec) <= set(_DISTS) | {"choice"}):
        return [f"{where} = {_short(spec)}: expected {{ normal = {{ mean, std }} }}, {{ uniform = {{ low, high }} }} "
                "or { choice = [values] }"]
    (kind, v), = spec.items()
    if kind == "choice":
        if not isinstance(v, list) or not v:
            return [f"{where}.choice = {_short(v)}: expected a non-empty list of values"]
        return []
    need = _DISTS[kind]
    if not isinstance(v, dict):
        return [f"{where}.{kind} = {_short(v)}: expected a table with {', '.join(need)}"]
    out = [f"{where}.{kind}.{k}: unknown key; the keys are {', '.join(need)}" for k in v if k not in need]
    for k in need:
        if k not in v:
            out.append(f"{where}.{kind}.{k}: required, missing")
            continue
        x = v[k]
        xs = x if isinstance(x, list) else [x]
        if not xs or not all(_is_num(e) and math.isfinite(e) for e in xs):
            out.append(f"{where}.{kind}.{k} = {_short(x)}: must be a finite number or a non-empty list of them")
        elif k == "std" and any(e < 0 for e in xs):
            out.append(f"{where}.{kind}.std = {_short(x)}: must be >= 0")
    if not out and kind == "uniform":
        lo, hi = v["low"], v["high"]
        los, his = (lo if isinstance(lo, list) else [lo]), (hi if isinstance(hi, list) else [hi])
        if len(los) == len(his) and any(a > b for a, b in zip(los, his)):
            out.append(f"{where}.uniform: low = {_short(lo)} must not exceed high = {_short(hi)}")
    return out


def draw(spec, rng, shape_like):
    """One value of a random axis; ``shape_like`` is the base value (a list: one draw per entry)."""
    (kind, v), = spec.items()
    if kind == "choice":
        return v[int(rng.integers(len(v)))]
    n = len(shape_like) if isinstance(shape_like, list) else None
    a, b = (v["mean"], v["std"]) if kind == "normal" else (v["low"], v["high"])
    for x in (a, b):
        if isinstance(x, list) and n is not None and len(x) != n:
            raise ValueError(f"has {len(x)} entries, the field {n}")
        if isinstance(x, list) and n is None:
            raise ValueError(f"is a list of {len(x)}, the field a single number")
    size = n
    x = rng.normal(a, b, size=size) if kind == "normal" else rng.uniform(a, b, size=size)
    return [float(e) for e in x] if n is not None else float(x)


def _short(v) -> str:
    s = repr(v)
    return s if len(s) <= 120 else s[:60] + f" ... ({len(s)} characters)"


# -- reading ---------------------------------------------------------------------------------
def _format(err: ValidationError, doc) -> list[str]:
    """Pydantic's errors in the scenario style (paths, values, the closest valid key)."""
    from ..scenario import _format_errors

    return _format_errors(err, Study)


def parse_study(doc, source: str = "study", base_dir=None) -> "LoadedStudy":
    """Validate a study (TOML text or the dict of its tables); return a :class:`LoadedStudy`.

    ``base_dir``: the folder a ``base = "file.toml"`` path (and the scenario's own
    ``module:function`` references) are looked up from. Raises :class:`StudyError`.
    """
    if isinstance(doc, (bytes, str)):
        text = doc.decode("utf-8") if isinstance(doc, bytes) else doc
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise StudyError(source, [f"not valid TOML: {err}"]) from None
    if not isinstance(doc, dict):
        raise StudyError(source, [f"(top level): expected a table, got {type(doc).__name__}"])
    try:
        study = Study.model_validate(doc)
    except ValidationError as err:
        raise StudyError(source, _format(err, doc)) from None
    base_dir = Path(base_dir).resolve() if base_dir is not None else Path.cwd()
    errs = []
    if study.kind == "masp" and study.masp is None:
        study = study.model_copy(update={"masp": MaspSpec()})
    if study.kind != "masp" and study.masp is not None:
        errs.append(f"masp: only for kind = 'masp' (kind = {study.kind!r})")
    # the base scenario
    base_doc, base_source, scen_dir = None, "base", base_dir
    if isinstance(study.base, str):
        f = (base_dir / study.base)
        base_source = f"base = {study.base!r}"
        try:
            base_doc = tomllib.loads(f.read_bytes().decode("utf-8"))
            scen_dir = f.resolve().parent
        except OSError as err:
            errs.append(f"base = {study.base!r}: cannot read the scenario file {f} ({err.strerror})")
        except UnicodeDecodeError as err:
            errs.append(f"base = {study.base!r}: {f} is not a text file in UTF-8 (byte {err.start})")
        except tomllib.TOMLDecodeError as err:
            errs.append(f"base = {study.base!r}: {f} is not valid TOML: {err}")
    else:
        base_doc = study.base
    return LoadedStudy(study=study, source=source, base_dir=scen_dir, base_doc=base_doc, base_source=base_source,
                       pre_errors=errs)


def load_study_file(path) -> "LoadedStudy":
    """Read and validate a study file (its base scenario is looked up next to it)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise StudyError(str(path), [f"cannot read the file: {err.strerror}"]) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise StudyError(str(path), [f"not a text file in UTF-8 (a TOML study must be): byte {err.start} is "
                                     f"{data[err.start:err.start + 1]!r}"]) from None
    return parse_study(text, str(path), base_dir=path.resolve().parent)


class LoadedStudy:
    """A study file that passed its own schema, with its base scenario read (not yet planned)."""

    def __init__(self, study, source, base_dir, base_doc, base_source, pre_errors):
        self.study = study
        self.source = source
        self.base_dir = base_dir
        self.base_doc = base_doc
        self.base_source = base_source
        self.pre_errors = pre_errors

    def __repr__(self):
        return f"LoadedStudy({self.study.name!r}, kind={self.study.kind!r}, source={self.source!r})"
