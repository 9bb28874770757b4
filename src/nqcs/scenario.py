"""Scenario files: the whole model, its simulation and its seeds in one TOML file.

A scenario has five tables (see ``examples/*.toml`` for complete files)::

    name = "paper-fig1-rr"
    [system]            # kind = "robot-arms" | "batch-reactor" | "custom"
    [initial]           # xp0, xr0, (xc0)
    [[networks]]        # name, protocol, tau0, [networks.timing], [networks.trigger], [[networks.nodes]]
    [simulation]        # horizon, method, max_step, rtol, atol, engine, store, seeds, max_norm

``load_scenario(path)`` validates everything (pydantic, plus the cross-field rules of the
model) and raises :class:`ScenarioError` listing every problem with the path of the field
(``networks[1].timing.delay_max``), the value and what is allowed; unknown keys are refused
with the closest valid name. Nothing is simulated or written for an invalid file.
:func:`run_scenario` simulates it and writes a folder from which the run can be redone:
the scenario file, the resolved parameters, the package version and the seeds beside the
results and the report.
"""
from __future__ import annotations

import contextvars
import difflib
import importlib
import json
import math
import os
import platform
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictInt, ValidationError

from .errors import ProblemsError

__all__ = ["Scenario", "ScenarioError", "load_scenario", "read_scenario", "parse_scenario", "parse_scenario_doc",
           "build_system", "run_scenario", "RunInterrupted"]


class ScenarioError(ProblemsError):
    """An invalid scenario; ``errors`` lists ``"path: problem"`` strings, one per problem."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


Matrix = list[list[float]]


# -- components ------------------------------------------------------------------------------
class UniformQuantizerSpec(_M):
    kind: Literal["uniform"]
    error_bound: float = Field(gt=0, description="n: bound on |q(z) - z| inside the range")
    range: float = Field(math.inf, gt=0, description="m: the range (inf: never saturates)")


class NoQuantizerSpec(_M):
    kind: Literal["none"]


class ZoomSpec(_M):
    mu0: float = Field(1.0, gt=0)
    omega: float = Field(1.0, gt=0, le=1)
    mu_min: float = Field(0.0, ge=0)
    zoom_out: float | None = Field(None, gt=1)


class NodeSpec(_M):
    name: str = Field(min_length=1)
    signals: list[str] = Field(min_length=1)
    quantizer: Annotated[Union[UniformQuantizerSpec, NoQuantizerSpec], Field(discriminator="kind")] = \
        NoQuantizerSpec(kind="none")
    zoom: ZoomSpec = ZoomSpec()


class TimingSpec(_M):
    law: Literal["constant", "uniform", "trace"] = "constant"
    interval_max: float = Field(gt=0, description="T_i, the MASP")
    delay_max: float = Field(0.0, ge=0, description="Delta_i, the MAD")
    interval_min: float | None = Field(None, gt=0, description="eps_i, the smallest interval (uniform law)")
    interval: float | None = Field(None, gt=0, description="constant law: the interval (default interval_max)")
    delay: float | None = Field(None, ge=0, description="constant law: the delay (default delay_max)")
    intervals: list[float] | None = None
    delays: list[float] | None = None
    repeat: bool = False


class TimeTriggerSpec(_M):
    kind: Literal["time"]


class WeightedWSpec(_M):
    """``W_i = omega |selected errors| + |mu_i|`` (Section V's text; :class:`nqcs.WeightedW`)."""

    kind: Literal["weighted"]
    omega: float = Field(gt=0)
    channels: list[Literal["eta", "p", "r", "c", "f"]] = Field(default_factory=lambda: ["eta", "c"], min_length=1)


class ETMSpec(_M):
    kind: Literal["paper-etm"]
    gamma: float = Field(gt=0)
    rho: float = Field(ge=0)
    lambda_bar: float = Field(ge=0, lt=1)
    W: Union[Annotated[list[Literal["eta", "p", "r", "c", "f", "mu"]], Field(min_length=1)], WeightedWSpec] = Field(
        default_factory=lambda: ["eta", "r", "mu"],
        description="a list of channels: NormW |(channels)|; or {kind = 'weighted', omega, channels}")


class ArmsETMSpec(_M):
    """The robot arms' ETM with the constants of Section V computed by nqcs (see docs/paper-notes.md)."""

    kind: Literal["robot-arms-etm"]
    rho_fraction: float = Field(0.5, ge=0, lt=1)
    W: Literal["example-text", "eq-33"] = "example-text"
    omega: float | None = Field(None, gt=0, description="omega_i of the example-text W (default: the midpoint)")


TriggerSpec = Annotated[Union[TimeTriggerSpec, ETMSpec, ArmsETMSpec], Field(discriminator="kind")]


class NetworkSpec(_M):
    name: str = Field(min_length=1)
    protocol: Literal["round-robin", "rr", "try-once-discard", "tod"] = "round-robin"
    tau0: float = Field(0.0, ge=0)
    timing: TimingSpec
    trigger: TriggerSpec = TimeTriggerSpec(kind="time")
    nodes: list[NodeSpec] = Field(min_length=1)


# -- systems ---------------------------------------------------------------------------------
class LinearSystemSpec(_M):
    kind: Literal["linear"]
    A: Matrix
    B: Matrix
    C: Matrix
    D: Matrix | None = None
    state_names: list[str] | None = None
    input_names: list[str] | None = None
    output_names: list[str] | None = None


class PythonSystemSpec(_M):
    kind: Literal["python"]
    dynamics: str | None = Field(None, description="'module:function' f(t, x, u, params)")
    output: str = Field(description="'module:function' g(t, x, u, params)")
    n_states: int = Field(ge=0)
    n_inputs: int = Field(ge=0)
    n_outputs: int = Field(ge=0)
    params: dict[str, Union[float, list[float], Matrix]] = Field(default_factory=dict)
    state_names: list[str] | None = None
    input_names: list[str] | None = None
    output_names: list[str] | None = None


class LinearControllerSpec(_M):
    kind: Literal["linear"]
    A: Matrix | None = None
    B: Matrix | None = None
    C: Matrix | None = None
    D: Matrix
    input: Literal["error", "stacked"] = Field("error", description="error: y^_p - y^_r; stacked: (y^_p, y^_r)")
    output_names: list[str] | None = Field(None, description="names of u_c: the signals 'uc.<name>'")


class GainFeedforwardSpec(_M):
    kind: Literal["gain"]
    K: Matrix
    output_names: list[str] | None = Field(None, description="names of u_f: the signals 'uf.<name>'")


class PythonFeedforwardSpec(_M):
    kind: Literal["python"]
    output: str
    params: dict[str, Union[float, list[float], Matrix]] = Field(default_factory=dict)
    output_names: list[str] | None = Field(None, description="names of u_f: the signals 'uf.<name>'")


PlantSpec = Annotated[Union[LinearSystemSpec, PythonSystemSpec], Field(discriminator="kind")]


class CustomSystemSpec(_M):
    kind: Literal["custom"]
    plant: PlantSpec
    controller: Annotated[Union[LinearControllerSpec, PythonSystemSpec], Field(discriminator="kind")]
    reference: PlantSpec | None = None
    feedforward: Annotated[Union[GainFeedforwardSpec, PythonFeedforwardSpec], Field(discriminator="kind")] | None \
        = None


_Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
_Fin = Annotated[float, Field(allow_inf_nan=False)]


class RobotArmsSpec(_M):
    kind: Literal["robot-arms"]
    a: tuple[_Pos, _Pos] = (9.81 * 0.2, 9.81 * 0.3)
    c: tuple[_Pos, _Pos] = (2.0, 4.0)                  # a_i, c_i > 0 (eq 31); the controller divides by c_i
    b: tuple[tuple[_Fin, _Fin], tuple[_Fin, _Fin]] = ((-0.1, -0.1), (0.1, 0.1))
    uf_amplitude: _Fin = 5.0
    uf_frequency: _Fin = 5.0


class BatchReactorSpec(_M):
    kind: Literal["batch-reactor"]


SystemSpec = Annotated[Union[RobotArmsSpec, BatchReactorSpec, CustomSystemSpec], Field(discriminator="kind")]


class InitialSpec(_M):
    xp0: list[float]
    xr0: list[float]
    xc0: list[float] | None = None


def _a_number(v):
    """TOML numbers only: "8" or true is not a horizon (pydantic's lax mode would convert them)."""
    if isinstance(v, (str, bool)):
        raise ValueError(f"must be a number, got {v!r}")
    return v


_Num = Annotated[float, BeforeValidator(_a_number)]


class SimulationSpec(_M):
    horizon: _Num = Field(gt=0)
    method: Literal["rk4", "rk45", "dop853"] = "rk4"
    # None: the method's default (nqcs.simulate.default_max_step: 1e-3 for rk4, no bound for the adaptive ones)
    max_step: Optional[_Num] = Field(None, gt=0)
    rtol: _Num = Field(1e-10, gt=0)
    atol: _Num = Field(1e-12, gt=0)
    engine: Literal["auto", "fast", "reference"] = "auto"
    store: Union[Literal["full", "events"], Annotated[StrictInt, Field(ge=1)]] = "full"
    seeds: list[Annotated[StrictInt, Field(ge=0)]] = Field(default_factory=lambda: [0], min_length=1)
    max_norm: _Num = Field(1e8, gt=0)
    # a repeated seed is refused by nqcs.simulate.duplicate_seeds (the rule simulate_batch follows too)


class Scenario(_M):
    name: str = Field(min_length=1)
    description: str = ""
    system: SystemSpec
    initial: InitialSpec
    networks: list[NetworkSpec] = Field(min_length=1)
    simulation: SimulationSpec


# -- errors ----------------------------------------------------------------------------------
_TAGS = {"uniform", "none", "time", "paper-etm", "robot-arms-etm", "linear", "python", "gain", "custom",
         "robot-arms", "batch-reactor", "str", "int", "float", "list[float]", "list[list[float]]",
         "literal['full','events']", "constrained-int"}


def _is_tag(part) -> bool:
    """A union member's tag in a pydantic error location (``list[literal[...]]``, ``WeightedWSpec``), not a field."""
    return isinstance(part, str) and (part in _TAGS or part.startswith(("function-", "literal[", "union["))
                                      or "[" in part or part in _SPEC_NAMES)


def _path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _is_tag(part):
            continue   # a union's tag, not a field
        else:                                  # a key TOML writes bare, else quoted as TOML would (" ame")
            key = str(part)
            key = key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)
            out += ("." if out else "") + key
    return out or "(top level)"


_SPEC_NAMES = {name for name, obj in list(globals().items()) if isinstance(obj, type) and issubclass(obj, BaseModel)}


def _models(ann) -> list:
    """Every pydantic model class inside a type annotation."""
    import typing

    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    return [m for a in typing.get_args(ann) for m in _models(a)]


def _fields_at(loc, root=None) -> list[str]:
    """The valid keys of the table at ``loc[:-1]`` (following union tags), for suggestions.

    ``root``: the model the path starts from (the scenario; a study file's model for :mod:`nqcs.studies`).
    """
    import typing

    models = [root or Scenario]
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        nxt = [m2 for m in models if part in m.model_fields for m2 in _models(m.model_fields[part].annotation)]
        if nxt:
            models = nxt
            continue
        tagged = [m for m in models if "kind" in m.model_fields
                  and part in typing.get_args(m.model_fields["kind"].annotation)]
        if tagged:
            models = tagged
    return sorted({f for m in models for f in m.model_fields})


def _format_errors(err: ValidationError, root=None) -> list[str]:
    out = []
    for e in err.errors(include_url=False):
        loc, typ = e["loc"], e["type"]
        path = _path(loc)
        if typ == "extra_forbidden":
            key = loc[-1]
            valid = _fields_at(loc, root)
            near = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.5)
            hint = f"; did you mean '{near[0]}'?" if near else ""
            out.append(f"{path}: unknown key '{key}'{hint} (valid keys: {', '.join(valid)})")
        elif typ == "missing":
            out.append(f"{path}: required, missing")
        elif typ == "union_tag_invalid":
            tags = e.get("ctx", {}).get("expected_tags", "")
            out.append(f"{path}: kind={e['input'].get('kind') if isinstance(e['input'], dict) else e['input']!r} is "
                       f"not one of {tags}")
        else:
            shown = repr(e["input"])
            if len(shown) > 200:                 # a huge array is named, not printed
                shown = shown[:80] + f" ... ({len(shown)} characters)"
            out.append(f"{path} = {shown}: {e['msg'][0].lower() + e['msg'][1:]}")
    return out


# -- semantic checks with paths ----------------------------------------------------------------
def _check_timing(i, t: TimingSpec) -> list[str]:
    p = f"networks[{i}].timing"
    errs = []
    if t.delay_max > t.interval_max:
        errs.append(f"{p}.delay_max = {t.delay_max!r}: must not exceed interval_max = {t.interval_max!r} "
                    "(Assumption 2: delays in [0, min(Delta, h)])")
    if t.interval_min is not None and t.interval_min >= t.interval_max:
        errs.append(f"{p}.interval_min = {t.interval_min!r}: must be smaller than interval_max = {t.interval_max!r}")
    if t.law == "uniform" and t.interval_min is None:
        errs.append(f"{p}.interval_min: required by law = 'uniform' (0 < interval_min < interval_max)")
    if t.law == "constant":
        h = t.interval if t.interval is not None else t.interval_max
        if t.interval is not None and t.interval > t.interval_max:
            errs.append(f"{p}.interval = {t.interval!r}: must not exceed interval_max = {t.interval_max!r}")
        if t.delay is not None and t.delay > min(t.delay_max, h):
            errs.append(f"{p}.delay = {t.delay!r}: must lie in [0, min(delay_max, interval)] = "
                        f"[0, {min(t.delay_max, h)!r}]")
    if t.law == "trace" and not t.intervals:
        errs.append(f"{p}.intervals: required by law = 'trace' (a non-empty list)")
    if t.law != "trace" and (t.intervals is not None or t.delays is not None):
        errs.append(f"{p}.intervals/delays: only for law = 'trace' (law = {t.law!r})")
    return errs


#: The folder of the scenario file being read: 'module:function' is imported from there first.
_BASE_DIR: contextvars.ContextVar = contextvars.ContextVar("nqcs_scenario_dir", default=None)


def _sibling_path(base: Path, mod: str):
    """The file (``name.py``) or package folder of module ``mod`` in the scenario's folder ``base``, or ``None``."""
    top, _, rest = mod.partition(".")
    if not top.isidentifier():
        return None
    if (base / top / "__init__.py").is_file():
        return base / top
    if (base / f"{top}.py").is_file() and not rest:
        return base / f"{top}.py"
    return None


def scenario_modules(sc, base: Path) -> list[dict]:
    """The ``module:function`` references of a scenario: ``{"ref", "sibling", "file", "sha256"}`` each, where
    ``sibling`` is the module's file or package folder next to the scenario (which a run folder copies, so that
    ``nqcs run <folder>/scenario.toml`` runs again from the folder alone), else ``None`` (a module on
    ``sys.path``, recorded with its file and hash only); then, with ``ref`` ``None``, the other modules of the
    scenario's folder that its modules imported when they were loaded (``from consts import K``; a module
    imported only inside a function, at run time, is not seen: import it at the top of the module). Call
    it after the scenario is read.
    ``sha256``: of the module's file, or of every Python file of a package folder."""
    import importlib.util

    refs = []

    def walk(v):
        if isinstance(v, dict):
            for k, x in v.items():
                if k in ("dynamics", "output") and isinstance(x, str) and ":" in x:
                    refs.append(x)
                else:
                    walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)

    walk(sc.model_dump(mode="python"))
    out, seen = [], set()
    for ref in refs:
        if ref in seen:
            continue
        seen.add(ref)
        mod = ref.partition(":")[0]
        where = _sibling_path(Path(base), mod)
        file = None
        if where is not None:
            file = _package_file(where, mod.partition(".")[2]) if where.is_dir() else where
        else:
            try:
                spec = importlib.util.find_spec(mod)
                file = Path(spec.origin) if spec is not None and spec.origin and spec.has_location else None
            except (ImportError, ValueError):
                file = None
        digest = _digest(where if where is not None else file)
        out.append({"ref": ref, "sibling": None if where is None else where.name,
                    "file": None if file is None else str(file), "sha256": digest})
    # and what those modules import from the scenario's folder (``from consts import K`` in model.py): every
    # module of this process whose file is a module or a package directly in that folder
    named = {m["sibling"] for m in out if m["sibling"]}
    for name, where in sorted(_folder_modules(Path(base), named).items()):
        if name in named:
            continue
        file = where / "__init__.py" if where.is_dir() else where
        out.append({"ref": None, "sibling": name, "file": str(file), "sha256": _digest(where)})
    return out


def _package_file(pkg: Path, rest: str) -> Path:
    """The file of submodule ``rest`` (``a.b``) of the package folder ``pkg`` (its ``__init__.py`` for ``""``)."""
    p = pkg.joinpath(*rest.split(".")) if rest else pkg
    return p / "__init__.py" if p.is_dir() else p.with_suffix(".py")


def _digest(where):
    """SHA-256 of a module file, or of a package folder's Python files (their paths and bytes, sorted), ``None``
    when unreadable."""
    import hashlib

    if where is None:
        return None
    h = hashlib.sha256()
    try:
        if Path(where).is_dir():
            for f in sorted(Path(where).rglob("*.py")):
                if "__pycache__" in f.parts:
                    continue
                h.update(str(f.relative_to(where)).encode() + b"\0" + f.read_bytes() + b"\0")
        else:
            h.update(Path(where).read_bytes())
    except OSError:
        return None
    return h.hexdigest()


def _folder_modules(base: Path, named=()) -> dict:
    """``{name: path}`` of the modules of the folder ``base`` (a file ``x.py`` directly in it, or a package
    directly in it) that the scenario modules of that folder imported in this process (:func:`_sibling`
    records them; their files as they are now); never nqcs itself, never a module imported for another reason
    (a driver script's own, with the folder on ``sys.path``)."""
    try:
        root = base.resolve()
    except OSError:
        return {}
    found = {}
    for entry in sorted(_FOLDER_IMPORTS.get(root, ((), ()))[1]):
        # by file, not by the module in sys.modules: a module of the same name from another folder may have
        # taken its place since (_unshadow), and this folder's model still uses its own
        if entry not in named and (root / entry).exists():
            found[entry] = root / entry
    return found


def _sibling(base: Path, mod: str):
    """Module ``mod`` (``name`` or ``package.sub``) from the scenario's folder ``base``, or ``None`` if it is not there.

    It is loaded under a name made from its file's path (``nqcs_scenario_<hash>_<name>``), so that two scenarios
    in different folders with a ``model.py`` each get their own, and loaded once per process per file.
    """
    import hashlib
    import importlib.util
    import sys

    where = _sibling_path(base, mod)
    if where is None:
        return None
    top, _, rest = mod.partition(".")
    file, search = (where / "__init__.py", [str(where)]) if where.is_dir() else (where, None)
    name = f"nqcs_scenario_{hashlib.sha256(str(file.resolve()).encode()).hexdigest()[:12]}_{top}"
    m = sys.modules.get(name)
    if m is None:
        spec = importlib.util.spec_from_file_location(name, file, submodule_search_locations=search)
        m = importlib.util.module_from_spec(spec)
        sys.modules[name] = m
        _unshadow(base)
        before = set(sys.modules)
        try:
            spec.loader.exec_module(m)
        except BaseException:
            del sys.modules[name]
            raise
        finally:
            _record_imports(base, set(sys.modules) - before)
    return importlib.import_module(f"{name}.{rest}") if rest else m


#: per scenario folder (resolved): the names of the modules of that folder that its modules imported, and their
#: entries in it (``consts.py``, a package folder), kept for the run folder, which copies them (scenario_modules)
_FOLDER_IMPORTS: dict = {}


def _in_folder(m, root: Path):
    """The top-level entry (``x.py`` or a package folder) directly in ``root`` that module ``m`` comes from."""
    f = getattr(m, "__file__", None)
    if not f:
        return None
    try:
        rel = Path(f).resolve().relative_to(root)
    except (ValueError, OSError):
        return None
    first = rel.parts[0]
    if len(rel.parts) == 1 and first.endswith(".py"):
        return first
    if len(rel.parts) > 1 and (root / first / "__init__.py").is_file():
        return first
    return None


def _record_imports(base: Path, names) -> None:
    import sys

    root = base.resolve()
    mods, entries = _FOLDER_IMPORTS.setdefault(root, (set(), set()))
    for n in names:
        m = sys.modules.get(n)
        entry = _in_folder(m, root) if m is not None else None
        if entry is not None and not n.startswith("nqcs_scenario_") and n != "nqcs" and not n.startswith("nqcs."):
            mods.add(n)
            entries.add(entry)


def _unshadow(base: Path) -> None:
    """Forget the modules that another scenario folder's modules imported by a name that a module of ``base``
    would import too (``from consts import K``, with a ``consts.py`` in both folders): Python keeps the first
    under its plain name, and the second scenario's model would read the first one's constants, silently.
    Only modules recorded for another scenario folder (:func:`_record_imports`) are forgotten, never a
    module of the standard library or of an installed package."""
    import sys

    root = base.resolve()
    for other, (names, _) in _FOLDER_IMPORTS.items():
        if other == root:
            continue
        for n in list(names):
            top = n.partition(".")[0]
            if not ((root / f"{top}.py").is_file() or (root / top / "__init__.py").is_file()):
                continue
            m = sys.modules.get(n)
            if m is not None and _in_folder(m, other) is not None:
                del sys.modules[n]


def _import(ref: str, path: str):
    """``module:function``, the module looked up next to the scenario file first (keyed by that file's path, not
    its name), then on ``sys.path``."""
    import sys

    if not isinstance(ref, str) or ":" not in ref:
        raise ScenarioError("scenario", [f"{path} = {ref!r}: expected 'module:function'"])
    mod, _, fn = ref.partition(":")
    base = _BASE_DIR.get()
    added = base is not None and str(base) not in sys.path
    if added:                                   # for the imports of a module next to the scenario
        sys.path.insert(0, str(base))
    try:
        m = _sibling(base, mod) if base is not None else None
        obj = getattr(m if m is not None else importlib.import_module(mod), fn)
    except Exception as err:  # noqa: BLE001 - a user module that fails to import (or raises) is a problem of the file
        where = f" (looked next to the scenario, in {base}, and on sys.path)" if base is not None else ""
        raise ScenarioError("scenario", [f"{path} = {ref!r}: cannot import it ({type(err).__name__}: {err}){where}"]
                            ) from None
    finally:
        if added:
            sys.path.remove(str(base))
    if not callable(obj):
        raise ScenarioError("scenario", [f"{path} = {ref!r}: is not callable"])
    return obj


def _names(spec) -> dict:
    """``output_names`` of a spec, when it gives them (the names that 'uc.<name>' and 'uf.<name>' refer to)."""
    return {} if getattr(spec, "output_names", None) is None else {"output_names": spec.output_names}


def _params(d):
    return {k: (np.asarray(v, dtype=float) if isinstance(v, list) else float(v)) for k, v in d.items()}


def _plant_from(spec, path, name):
    from .systems import System

    if isinstance(spec, LinearSystemSpec):
        try:
            A = np.asarray(spec.A, dtype=float)
            return System.linear(A, spec.B, spec.C, spec.D, name=name, state_names=spec.state_names,
                                 input_names=spec.input_names, output_names=spec.output_names)
        except (ValueError, TypeError) as err:
            raise ScenarioError("scenario", [f"{path}: {err}"]) from None
    dyn = _import(spec.dynamics, f"{path}.dynamics") if spec.dynamics else None
    out = _import(spec.output, f"{path}.output")
    try:
        return System(n_states=spec.n_states, n_inputs=spec.n_inputs, n_outputs=spec.n_outputs, dynamics=dyn,
                      output=out, params=_params(spec.params), name=name, state_names=spec.state_names,
                      input_names=spec.input_names, output_names=spec.output_names)
    except (ValueError, TypeError) as err:
        raise ScenarioError("scenario", [f"{path}: {err}"]) from None


def _controller_from(spec, path, n_y):
    from .systems import System

    if isinstance(spec, PythonSystemSpec):
        return _plant_from(spec, path, "controller")
    D = np.atleast_2d(np.asarray(spec.D, dtype=float))
    nin = n_y if spec.input == "error" else 2 * n_y
    if D.shape[1] != nin:
        raise ScenarioError("scenario", [f"{path}.D: has {D.shape[1]} columns, expected {nin} (input = "
                                         f"{spec.input!r}, n_y = {n_y})"])

    def widen(M):
        M = np.atleast_2d(np.asarray(M, dtype=float))
        return np.hstack((M, -M)) if spec.input == "error" else M

    try:
        if spec.A is None:
            return System.static_gain(widen(D), name="controller", **_names(spec))
        return System.linear(spec.A, widen(spec.B), spec.C, widen(D), name="controller", **_names(spec))
    except (ValueError, TypeError) as err:
        raise ScenarioError("scenario", [f"{path}: {err}"]) from None


_ARM_SIGNAL = re.compile(r"^(?:yp|yr)(?:\[(\d+)\]|\.q(\d)\d)$|^(?:uc|uf)(?:\[(\d+)\]|\.u(\d))$")


def _signal_arm(sig):
    """The arm (0, 1, ...) of one signal reference of the robot arms, ``None`` if it does not name one."""
    m = _ARM_SIGNAL.match(sig)
    if m is None:
        return None
    y_idx, y_arm, u_idx, u_arm = m.groups()
    return (int(y_idx) // 2 if y_idx is not None else int(y_arm) - 1 if y_arm is not None
            else int(u_idx) if u_idx is not None else int(u_arm) - 1)


def _arm_of(i, n, networks=()) -> int:
    """The robot arm (0 or 1) whose signals network ``n`` carries; ScenarioError if not exactly one, or if another
    of ``networks`` carries signals of that arm too (the example's derivation has one network per arm)."""
    arms = set()
    for nd in n.nodes:
        for sig in nd.signals:
            a = _signal_arm(sig)
            if a is None:
                raise ScenarioError("scenario", [f"networks[{i}].trigger.kind = 'robot-arms-etm': cannot tell the arm "
                                                 f"of signal {sig!r} (use e.g. 'yp[0]', 'yp.q11', 'uc[1]', 'uc.u2')"])
            arms.add(a)
    if len(arms) == 1 and arms <= {0, 1}:
        arm = next(iter(arms))
        for k, other in enumerate(networks):
            if k == i or other is None:
                continue
            sigs = [s for nd in other.nodes for s in nd.signals]
            # a whole channel ('yp') carries both arms
            if any(_signal_arm(s) == arm or s in ("yp", "yr", "uc", "uf") for s in sigs):
                raise ScenarioError("scenario", [
                    f"networks[{i}].trigger.kind = 'robot-arms-etm': network '{n.name}' carries arm {arm + 1}, but "
                    f"network '{other.name}' carries signals of arm {arm + 1} too; the example's ETM constants "
                    "(Section V) are derived for one network per arm: put the arm's nodes on one network, or give "
                    "a 'paper-etm' with your own constants"])
    if len(arms) != 1 or not arms <= {0, 1}:
        raise ScenarioError("scenario", [
            f"networks[{i}].trigger.kind = 'robot-arms-etm': the example's ETM constants belong to one arm, but "
            f"network '{n.name}' carries signals of arm(s) {sorted(a + 1 for a in arms)}; give a 'paper-etm' with "
            "your own constants instead"])
    return arms.pop()


def _arms_trigger(i, n, nodes, params, networks=()):
    """The example's ETM for the arm network ``n`` carries, from that network's own nodes (``ell_i``),
    quantizers and zooms."""
    from .examples import robot_arms as ra
    from .triggers import PaperETM

    t = n.trigger
    if t.omega is not None and t.W != "example-text":
        raise ScenarioError("scenario", [f"networks[{i}].trigger.omega = {t.omega!r}: omega weighs the errors of the "
                                         "example-text W only; remove it or set W = 'example-text'"])
    arm = _arm_of(i, n, networks)
    q = [nd for nd in nodes if nd.quantizer is not None]
    n_max = max((nd.quantizer.constants(len(nd.signals))[1] for nd in q), default=0.0)
    om_max = max((nd.zoom.omega for nd in q), default=0.0)
    try:
        k_ = ra.etm_constants(n.protocol, t.rho_fraction, params, w_omega=t.omega, error_bound=n_max,
                              zoom_omega=om_max, ell=len(nodes))[arm]
    except ValueError as err:
        raise ScenarioError("scenario", [f"networks[{i}].trigger.omega: {err}"]) from None
    return PaperETM(gamma=k_["gamma0"], rho=k_["rho"], lambda_bar=k_["lambda_bar"], W=ra.example_w(t.W, k_["omega"]))


def _feedforward_from(spec, plant, n_r):
    from .systems import System

    if isinstance(spec, GainFeedforwardSpec):
        K = np.atleast_2d(np.asarray(spec.K, dtype=float))
        if K.shape != (plant.n_inputs, n_r):
            raise ScenarioError("scenario", [f"system.feedforward.K: shape {K.shape}, expected "
                                             f"({plant.n_inputs}, {n_r}) (u_f = K x_r)"])
        try:
            return System.static_gain(K, name="feedforward", **_names(spec))
        except (ValueError, TypeError) as err:
            raise ScenarioError("scenario", [f"system.feedforward: {err}"]) from None
    out = _import(spec.output, "system.feedforward.output")
    try:
        return System(n_states=0, n_inputs=n_r, n_outputs=plant.n_inputs, output=out, params=_params(spec.params),
                      name="feedforward", **_names(spec))
    except (ValueError, TypeError) as err:
        raise ScenarioError("scenario", [f"system.feedforward: {err}"]) from None


def _system_parts(s) -> tuple[dict, list[str]]:
    """Plant, reference, controller and feedforward of a system spec, each built on its own (a problem in one
    does not hide another's). ``parts[k]`` is ``None`` where a part failed or depends on one that did;
    ``parts["complete"]`` says whether every part is there."""
    from .examples import batch_reactor as br
    from .examples import robot_arms as ra
    from .systems import System

    if isinstance(s, RobotArmsSpec):
        params = ra.Params(a=tuple(s.a), c=tuple(s.c), b=tuple(map(tuple, s.b)), uf_amplitude=s.uf_amplitude,
                           uf_frequency=s.uf_frequency)
        return dict(plant=ra.plant(params), ref=None, ctrl=ra.controller(params), ff=ra.feedforward(params),
                    params=params, ref_ok=True, ff_ok=True, complete=True), []
    if isinstance(s, BatchReactorSpec):
        return dict(plant=br.plant(), ref=None, ctrl=br.controller(), params=None, ref_ok=True, ff_ok=True,
                    ff=System.static_gain(np.zeros((2, 4)), name="no feedforward"), complete=True), []
    errs = []

    def part(build):
        try:
            return build()
        except ScenarioError as err:
            errs.extend(err.errors)
            return None

    plant = part(lambda: _plant_from(s.plant, "system.plant", "plant"))
    ref = part(lambda: _plant_from(s.reference, "system.reference", "reference")) if s.reference is not None else None
    ref_ok = s.reference is None or ref is not None
    # the controller's input width and the feedforward's shape are the plant's: checked only with a plant
    ctrl = part(lambda: _controller_from(s.controller, "system.controller", plant.n_outputs)) if plant else None
    ff = None
    if s.feedforward is not None and plant is not None and ref_ok:
        ff = part(lambda: _feedforward_from(s.feedforward, plant, (ref or plant).n_states))
    ff_ok = s.feedforward is None or ff is not None
    complete = plant is not None and ref_ok and ctrl is not None and ff_ok
    if complete:                                # how the parts fit together (NetworkedSystem's own rules)
        from .networks import part_problems

        more = [f"system: {m}" for m in part_problems(plant, ctrl, ref or plant, ff)]
        errs.extend(more)
        complete = not more
    return dict(plant=plant, ref=ref, ctrl=ctrl, ff=ff, params=None, ref_ok=ref_ok, ff_ok=ff_ok,
                complete=complete), errs


def _network_checks(i, n: NetworkSpec, system_kind) -> list[str]:
    """The problems of one network found without building anything (Assumption 2, tau0, the trigger's system)."""
    e = _check_timing(i, n.timing)
    if n.tau0 > n.timing.interval_max:
        e.append(f"networks[{i}].tau0 = {n.tau0!r}: must lie in [0, interval_max] = [0, {n.timing.interval_max!r}]")
    if isinstance(n.trigger, ArmsETMSpec) and system_kind is not None and system_kind != "robot-arms":
        e.append(f"networks[{i}].trigger.kind = 'robot-arms-etm': only for system.kind = 'robot-arms'")
    return e


def _duplicate_names(names) -> list[str]:
    """``networks[i].name`` for every network named like an earlier one (names that are strings)."""
    errs, first = [], {}
    for i, name in enumerate(names):
        if not isinstance(name, str):
            continue
        if name in first:
            errs.append(f"networks[{i}].name = {name!r}: already the name of networks[{first[name]}]")
        first.setdefault(name, i)
    return errs


def _build_network(i, n: NetworkSpec, params, networks=()):
    """The :class:`~nqcs.Network` of a spec whose own checks passed; raises ScenarioError."""
    from .networks import Network, Node
    from .quantizers import UniformQuantizer, Zoom
    from .timing import Constant, Trace, Uniform
    from .triggers import NormW, PaperETM, TimeTriggered, WeightedW

    t = n.timing
    try:
        if t.law == "constant":
            law = Constant(period=t.interval, delay=t.delay)
        elif t.law == "uniform":
            law = Uniform()
        else:
            law = Trace(t.intervals, t.delays, repeat=t.repeat)
        nodes = []
        for nd in n.nodes:
            q = None if isinstance(nd.quantizer, NoQuantizerSpec) else \
                UniformQuantizer(error_bound=nd.quantizer.error_bound, range=nd.quantizer.range)
            nodes.append(Node(nd.name, tuple(nd.signals), q, Zoom(mu0=nd.zoom.mu0, omega=nd.zoom.omega,
                                                                  mu_min=nd.zoom.mu_min, zoom_out=nd.zoom.zoom_out)))
        if isinstance(n.trigger, TimeTriggerSpec):
            trig = TimeTriggered()
        elif isinstance(n.trigger, ETMSpec):
            w = n.trigger.W
            W = WeightedW(w.omega, tuple(w.channels)) if isinstance(w, WeightedWSpec) else NormW(tuple(w))
            trig = PaperETM(gamma=n.trigger.gamma, rho=n.trigger.rho, lambda_bar=n.trigger.lambda_bar, W=W)
        else:
            trig = _arms_trigger(i, n, nodes, params, networks)
        return Network(n.name, nodes, T=t.interval_max, Delta=t.delay_max, eps=t.interval_min, timing=law,
                       protocol=n.protocol, trigger=trig, tau0=n.tau0)
    except (ValueError, TypeError) as err:
        if isinstance(err, ScenarioError):
            raise
        raise ScenarioError("scenario", [f"networks[{i}]: {err}"]) from None


def _signal_problems(parts, nodes) -> list[str]:
    """Every node's signal references checked against the system's channels, and the partition (a signal on one
    node only). ``nodes``: ``(path, signals)`` pairs. References to a channel whose part failed are skipped."""
    from .networks import _REF, _resolve

    plant = parts["plant"]
    if plant is None:
        return []
    from .networks import default_feedforward

    ff = parts["ff"] if parts["ff"] is not None else (
        default_feedforward(parts["ref"] or plant, plant.n_inputs) if parts["ff_ok"] and parts["ref_ok"] else None)
    names = {"yp": plant.output_names, "yr": (parts["ref"] or plant).output_names if parts["ref_ok"] else None,
             "uf": ff.output_names if ff is not None else None,
             "uc": parts["ctrl"].output_names if parts["ctrl"] is not None else None}
    errs, owner = [], {}
    for path, where, signals in nodes:
        for ref in signals:
            m = _REF.match(ref)
            if m is not None and names[m.group(1)] is None:
                continue                                   # that channel's part failed: reported there
            try:
                keys = _resolve(ref, where, {k: v or () for k, v in names.items()})
            except ValueError as err:
                errs.append(f"{path}: {err}")
                continue
            for key in keys:
                if key in owner:
                    errs.append(f"{path}: {where}: signal '{key[0]}[{key[1]}]' is already carried by {owner[key]} "
                                "(nodes must partition the signals)")
                owner.setdefault(key, where)
    return errs


def _node_signals(i, net_name, nodes) -> list:
    """``(path, where, signals)`` of the nodes of network ``i`` (specs or raw tables) whose signals are a list of
    strings; ``where`` names the network and node as :class:`~nqcs.NetworkedSystem` does."""
    out = []
    for k, nd in enumerate(nodes if isinstance(nodes, list) else []):
        if isinstance(nd, NodeSpec):
            sig, name = nd.signals, nd.name
        elif isinstance(nd, dict):
            sig, name = nd.get("signals"), nd.get("name")
        else:
            continue
        if isinstance(sig, list) and sig and all(isinstance(x, str) for x in sig):
            where = (f"network '{net_name}', node '{name}'" if isinstance(net_name, str) and isinstance(name, str)
                     else f"networks[{i}].nodes[{k}]")
            out.append((f"networks[{i}].nodes[{k}].signals", where, sig))
    return out


def _assemble(name, system_spec, system_kind, networks, raw_networks):
    """Build what can be built and collect every problem: ``(NetworkedSystem or None, parts, errors)``.

    ``networks``: a spec or ``None`` (it did not validate) per network; ``raw_networks``: the tables as written
    (their names and signals are still checked where a spec is missing).
    """
    from .networks import NetworkedSystem

    errs = []
    for i, n in enumerate(networks):
        if n is not None:
            errs.extend(_network_checks(i, n, system_kind))
        elif isinstance(raw_networks[i], dict):       # a network with schema errors: its timing may still be read
            errs.extend(_raw_network_checks(i, raw_networks[i]))
    errs.extend(_duplicate_names([n.name if n is not None else (r.get("name") if isinstance(r, dict) else None)
                                  for n, r in zip(networks, raw_networks)]))
    parts, perrs = _system_parts(system_spec) if system_spec is not None else (None, [])
    errs.extend(perrs)
    nets = []
    for i, n in enumerate(networks):
        if n is None or _network_checks(i, n, system_kind):
            nets.append(None)
            continue
        if isinstance(n.trigger, ArmsETMSpec) and (parts is None or parts["params"] is None):
            nets.append(None)                          # the arms' constants need a valid robot-arms system
            continue
        try:
            nets.append(_build_network(i, n, parts["params"] if parts else None, networks))
        except ScenarioError as err:
            errs.extend(err.errors)
            nets.append(None)
    if parts is not None:
        nodes = []
        for i, (n, r) in enumerate(zip(networks, raw_networks)):
            if n is not None:
                nodes += _node_signals(i, n.name, n.nodes)
            elif isinstance(r, dict):
                nodes += _node_signals(i, r.get("name"), r.get("nodes"))
        errs.extend(_signal_problems(parts, nodes))
    if errs or parts is None or not parts["complete"] or any(n is None for n in nets):
        return None, parts, errs
    try:
        return NetworkedSystem(plant=parts["plant"], controller=parts["ctrl"], networks=nets, reference=parts["ref"],
                               feedforward=parts["ff"], name=name), parts, []
    except (ValueError, TypeError) as err:
        msg = str(err)
        m = re.match(r"network '([^']+)', node '([^']+)'", msg)
        if m:
            i = [n.name for n in networks].index(m.group(1))
            k = [nd.name for nd in networks[i].nodes].index(m.group(2))
            return None, parts, [f"networks[{i}].nodes[{k}].signals: {msg}"]
        return None, parts, [f"system: {msg}"]


def _raw_network_checks(i, raw: dict) -> list[str]:
    """A network table with schema errors elsewhere: its timing and tau0, where those validate on their own."""
    try:
        t = TimingSpec.model_validate(raw.get("timing"))
    except (ValidationError, TypeError, ValueError):
        return []
    errs = _check_timing(i, t)
    tau0 = raw.get("tau0", 0.0)
    if isinstance(tau0, (int, float)) and not isinstance(tau0, bool) and 0 <= tau0 and tau0 > t.interval_max:
        errs.append(f"networks[{i}].tau0 = {tau0!r}: must lie in [0, interval_max] = [0, {t.interval_max!r}]")
    return errs


def build_system(sc: Scenario):
    """The :class:`~nqcs.NetworkedSystem` of a validated scenario (raises :class:`ScenarioError` listing every
    problem)."""
    system, _, errs = _assemble(sc.name, sc.system, sc.system.kind, list(sc.networks), [None] * len(sc.networks))
    if errs:
        raise ScenarioError("scenario", errs)
    return system


def _check_initial(ini: InitialSpec, parts) -> list[str]:
    """The initial states against the dimensions of the parts that were built."""
    errs = []
    dims = {"xp0": parts["plant"].n_states if parts["plant"] is not None else None,
            "xr0": (parts["ref"] or parts["plant"]).n_states if parts["plant"] is not None and parts["ref_ok"]
            else None,
            "xc0": parts["ctrl"].n_states if parts["ctrl"] is not None else None}
    for key, n in dims.items():
        v = getattr(ini, key)
        if n is None or (v is None and n == 0):
            continue
        if v is None:
            errs.append(f"initial.{key}: required, missing (length {n})")
        elif len(v) != n:
            errs.append(f"initial.{key} = {v!r}: has length {len(v)}, expected {n}")
        else:
            errs.extend(f"initial.{key}[{k}] = {x!r}: must be finite" for k, x in enumerate(v) if not math.isfinite(x))
    return errs


_OPTION_PATHS = {"t_final": "simulation.horizon", "max_step": "simulation.max_step",
                 "max_norm": "simulation.max_norm", "store": "simulation.store", "engine": "simulation.engine",
                 "seeds": "simulation.seeds", "method": "simulation.method", "rtol": "simulation.rtol",
                 "atol": "simulation.atol"}


def _check_options(sim: dict) -> list[str]:
    """What ``simulate`` would refuse of the options that validated (``sim``: field -> value): its one definition."""
    from .simulate import check_options

    given = {"t_final": sim.get("horizon", 1.0), "max_step": sim.get("max_step"),
             "max_norm": sim.get("max_norm", 1e8), "store": sim.get("store", "full"),
             "engine": sim.get("engine", "auto"), "method": sim.get("method", "rk4"),
             "rtol": sim.get("rtol", 1e-10), "atol": sim.get("atol", 1e-12),
             "seeds": list(sim.get("seeds", ()))}
    have = {"t_final": "horizon" in sim, "max_step": "max_step" in sim, "max_norm": "max_norm" in sim,
            "store": "store" in sim, "engine": "engine" in sim, "method": "method" in sim, "rtol": "rtol" in sim,
            "atol": "atol" in sim}
    errs = []
    for name, msg in check_options(**given):
        if not have.get(name, True):
            continue
        path = _OPTION_PATHS.get(name) or ("simulation." + name if name.startswith("seeds[") else name)
        errs.append(f"{path}: {msg.replace('t_final=', 'horizon=')}")
    return errs


def _check_traces(networks, horizon) -> list[str]:
    errs = []
    for i, n in enumerate(networks):
        if n is None:
            continue
        t = n.timing
        if t.law == "trace" and not t.repeat and t.intervals:
            last = max(t.intervals[0] - n.tau0, 0.0) + sum(t.intervals[1:])
            if last < horizon:
                errs.append(f"networks[{i}].timing.intervals: the trace ends at t = {last!r}, before horizon = "
                            f"{horizon!r}; give a longer trace or repeat = true")
    return errs


def _check_memory(sim: SimulationSpec, system) -> list[str]:
    """The run, tried in outline: the user's functions called once (a wrong shape shows here) and the memory."""
    from .compile import compile_model
    from .simulate import _available_memory, _store_every, memory_estimate

    try:
        model = compile_model(system)
    except Exception as err:  # noqa: BLE001 - whatever a user function raises is a problem of the file
        return [f"system: {type(err).__name__}: {err}"]
    est = memory_estimate(model, sim.horizon, _store_every(sim.store),
                          "reference" if sim.engine == "reference" else "fast")
    avail = 0.8 * _available_memory()
    if est["bytes"] > avail:
        return [f"simulation: a run needs about {est['bytes'] / 2 ** 30:.3g} GiB ({est['samples']:.4g} sampling "
                f"instants over horizon = {sim.horizon!r}), more than the {avail / 2 ** 30:.3g} GiB available; "
                "shorten the horizon, enlarge the smallest interval, or set store = 'events'"]
    return []


def parse_scenario(text: str, source: str = "scenario", base_dir=None):
    """Validate TOML text; return ``(Scenario, NetworkedSystem)`` or raise :class:`ScenarioError`.

    ``base_dir``: the folder ``module:function`` references are imported from first (the scenario's own).
    """
    token = _BASE_DIR.set(None if base_dir is None else Path(base_dir).resolve())
    try:
        return _parse(text, source)
    finally:
        _BASE_DIR.reset(token)


def _valid(model, value):
    """``model`` (a pydantic model or a type) validated from ``value``, or ``None``."""
    from pydantic import TypeAdapter

    try:
        if isinstance(model, type) and issubclass(model, BaseModel):
            return model.model_validate(value)
        return TypeAdapter(model).validate_python(value)
    except (ValidationError, TypeError, ValueError):
        return None


def _parse(text, source):
    """Every problem of the file in one pass: schema errors, then each check whose inputs are valid.

    A section (the system, each network, the initial states, each simulation option) that validates is
    checked even where another does not: a wrong horizon does not make a delay above its interval, a
    controller of the wrong shape or an unknown signal meaningless. Only what depends on a failed part
    (the initial state's length on a plant that could not be built) is left out.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(source, [f"not valid TOML: {err}"]) from None
    return _parse_doc(doc, source)


def parse_scenario_doc(doc: dict, source: str = "scenario", base_dir=None, *, run_checks: bool = True):
    """Validate a scenario already read into a dict (TOML's tables); as :func:`parse_scenario`.

    Used by :mod:`nqcs.studies`, which changes fields of a base scenario before validating each point.
    ``run_checks=False`` leaves out the run tried in outline (the model compiled, the user's functions
    called once, the memory a run needs), which :func:`simulate` checks again when it runs: a study's
    worker builds a point that its plan has validated in full.
    """
    token = _BASE_DIR.set(None if base_dir is None else Path(base_dir).resolve())
    try:
        return _parse_doc(doc, source, run_checks)
    finally:
        _BASE_DIR.reset(token)


def _parse_doc(doc, source, run_checks=True):
    try:
        sc = Scenario.model_validate(doc)
        schema, bad = [], set()
    except ValidationError as err:
        sc, schema = None, _format_errors(err)
        bad = {tuple(e["loc"][:2]) for e in err.errors(include_url=False)}
    if sc is not None:
        system_spec, initial, sim_spec = sc.system, sc.initial, sc.simulation
        networks, raw_nets, name = list(sc.networks), [None] * len(sc.networks), sc.name
    else:
        system_spec = _valid(SystemSpec, doc.get("system"))
        initial = _valid(InitialSpec, doc.get("initial"))
        sim_spec = _valid(SimulationSpec, doc.get("simulation"))
        raw_nets = doc.get("networks") if isinstance(doc.get("networks"), list) else []
        networks = [_valid(NetworkSpec, n) for n in raw_nets]
        name = doc.get("name") if isinstance(doc.get("name"), str) else "scenario"
    kind = doc.get("system", {}).get("kind") if isinstance(doc.get("system"), dict) else None
    system, parts, errs = _assemble(name, system_spec, kind if isinstance(kind, str) else None, networks, raw_nets)
    if initial is not None and parts is not None:
        errs += _check_initial(initial, parts)
    raw_sim = doc.get("simulation") if isinstance(doc.get("simulation"), dict) else {}
    sim = sim_spec.model_dump() if sim_spec is not None else {
        k: v for k, v in raw_sim.items() if k in SimulationSpec.model_fields and ("simulation", k) not in bad}
    opt_errs = _check_options(sim)
    errs += opt_errs
    if "horizon" in sim and not any(e.startswith("simulation.horizon") for e in opt_errs):
        errs += _check_traces(networks, sim["horizon"])
    errs = schema + [e for e in errs if e not in schema]
    if not errs and system is not None and run_checks:
        errs = _check_memory(sc.simulation, system)
    if errs:
        raise ScenarioError(source, errs)
    return sc, system


def load_scenario(path):
    """Read and validate a scenario file; return ``(Scenario, NetworkedSystem)``."""
    sc, system, _ = read_scenario(path)
    return sc, system


def read_scenario(path):
    """Read and validate a scenario file once; return ``(Scenario, NetworkedSystem, text)``.

    The text is what :func:`run_scenario` copies into the run folder: with it in memory, the
    file itself may be the folder's own ``scenario.toml`` (a run redone in place).
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ScenarioError(str(path), [f"cannot read the file: {err.strerror}"]) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ScenarioError(str(path), [f"not a text file in UTF-8 (a TOML scenario must be): byte {err.start} is "
                                        f"{data[err.start:err.start + 1]!r}"]) from None
    sc, system = parse_scenario(text, str(path), base_dir=path.parent)
    return sc, system, text


def _versions() -> dict:
    import numba
    import numpy
    import scipy

    from . import __version__

    return {"nqcs": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__}


class OutputError(ValueError):
    """The output folder cannot be used (a file, not writable, or a previous run's folder without overwrite)."""


#: What a run folder holds; with ``overwrite`` exactly these are replaced.
RUN_FILES = ("scenario.toml", "resolved.json", "meta.json", "summary.json", "report.html")


def safe_folder_name(name: str) -> str:
    """A scenario name as one folder name: letters, digits, ``.``, ``_`` and ``-`` only, never ``..`` or a path."""
    clean = re.sub(r"[^A-Za-z0-9._-]+", "-", str(name)).strip(".-")
    return clean or "scenario"


def default_out(sc) -> Path:
    """``out/<safe name>``: the scenario's name cannot steer the folder anywhere else."""
    return Path("out") / safe_folder_name(sc.name)


def _entry(p: Path) -> Path:
    """``p`` as one directory entry: its folder resolved, its own name kept (a link is not followed)."""
    p = Path(p)
    return Path(p.parent).resolve() / p.name


def _plan_out(out: Path, overwrite: bool, keep=None) -> list[Path]:
    """The checks of :func:`prepare_out`, with no side effect; returns the files a run would replace."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, not a folder")
    if not out.is_dir():
        return []
    owned = ([out / f for f in RUN_FILES] + sorted((out / "results").glob("seed_*.npz"))
             + sorted(out.glob(".*.part")) + sorted((out / "results").glob(".*.part")))   # left by a killed run
    present = [f for f in owned if f.exists() or f.is_symlink()]
    for f in present:
        if f.is_dir():
            raise OutputError(f"--out {out}: {f.relative_to(out)} is a folder where the run writes a file; "
                              "remove it or choose another folder")
    others = [f for f in out.iterdir() if f not in owned and f.name != "results"]
    if not (present or others):
        return []
    if not overwrite:
        raise OutputError(f"--out {out}: the folder is not empty ({len(present) + len(others)} entries, e.g. "
                          f"{(present + others)[0].name}); pass --overwrite to replace a previous run's "
                          "files, or choose another folder")
    if keep is not None:
        inputs = {_entry(keep)}
        for f in present:
            if _entry(f) in inputs and f.name != "scenario.toml":
                raise OutputError(f"--out {out}: the scenario file {keep} is the run folder's {f.relative_to(out)}, "
                                  "which the run replaces; copy it out of the folder first")
    return present


def _clear_out(out: Path, present, keep=None) -> None:
    """Remove a previous run's files (never the input file ``keep``), create ``results/``, check it is writable."""
    spared = {_entry(keep)} if keep is not None else set()
    for f in present:
        if _entry(f) not in spared:         # the input scenario.toml is replaced by its own text, not deleted
            f.unlink()
    try:
        (out / "results").mkdir(parents=True, exist_ok=True)
        probe = out / ".nqcs-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise OutputError(f"--out {out}: cannot write there ({err.strerror})") from None


def prepare_out(out, overwrite: bool = False, *, keep=None) -> Path:
    """Check (and, with ``overwrite``, clear what a run owns in) the output folder; raise :class:`OutputError`.

    ``keep``: the input scenario file; it is never deleted (where it is the folder's own
    ``scenario.toml``, the run writes its text back; any other file of the run is refused).
    """
    out = Path(out)
    _clear_out(out, _plan_out(out, overwrite, keep), keep)
    return out


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_scenario`; ``out`` is the folder, ``written`` whether it was touched (its
    ``summary.json`` then says ``state = "interrupted"``), ``seeds_done`` the seeds whose results it holds."""

    def __init__(self, out, written: bool, seeds_done):
        super().__init__()
        self.out, self.written, self.seeds_done = Path(out), written, list(seeds_done)


def _copy_modules(base: Path, out: Path, mods) -> None:
    """Copy the scenario's sibling modules (:func:`scenario_modules`) into the run folder, each atomically; a
    module that already is the folder's own (a run redone in place) is left as it is."""
    import shutil
    import tempfile

    from .fileio import atomic_write

    for name in sorted({m["sibling"] for m in mods if m["sibling"]}):
        src, dst = Path(base) / name, out / name
        if dst.exists() and src.resolve() == dst.resolve():
            continue
        if src.is_dir():
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".part", dir=out))
            try:
                shutil.copytree(src, tmp / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
                if dst.is_dir() and not dst.is_symlink():
                    shutil.rmtree(dst)
                elif dst.exists() or dst.is_symlink():
                    dst.unlink()
                os.replace(tmp / name, dst)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        else:
            with atomic_write(dst, "wb") as fh:
                fh.write(src.read_bytes())


def run_scenario(path, out, *, progress=None, echo=None, overwrite: bool = False, loaded=None) -> dict:
    """Simulate a scenario file (every seed) and write the run folder; returns the summary.

    The folder holds ``scenario.toml`` (the file as given), ``resolved.json`` (every parameter,
    defaults included), ``meta.json`` (versions, seeds, engine, the ``module:function`` references with
    their files' hashes), ``results/seed_<k>.npz``, ``summary.json``, ``report.html``, and a copy of each
    module the scenario imports from its own folder (``model.py``, or a package), so that
    ``nqcs run <folder>/scenario.toml`` runs again from the folder alone. ``progress(k, t)`` is called with the seed index and
    the simulated time. Every file is written atomically; ``summary.json`` is written first, the
    moment the folder is prepared, and says ``"complete": true`` only once every seed ran: an
    interrupted run (Ctrl-C, raised as :class:`RunInterrupted`) leaves
    ``"state": "interrupted"`` with the seeds that finished, a failed one ``"state": "failed"`` and
    the error. A folder with files in it is refused unless ``overwrite``; the input file is never
    deleted (``nqcs run o/scenario.toml --out o --overwrite`` redoes a run in place).
    ``loaded``: what :func:`read_scenario` returned for ``path``, so that the file is read once.
    """
    from .fileio import write_json, write_text
    from .report import write_report
    from .simulate import simulate

    path, out = Path(path), Path(out)
    sc, system, text = loaded if loaded is not None else read_scenario(path)   # raises before anything is written
    present = _plan_out(out, overwrite, keep=path)                             # so does this
    sim = sc.simulation
    runs = []
    meta = {"scenario": sc.name, "source": str(path), "seeds": list(sim.seeds), "engines": []}

    def finish(state, error=None):
        meta["engines"] = sorted({r["engine"] for r in runs})
        meta["engine_info"] = {str(r["seed"]): r.get("engine_info") for r in runs}
        meta["state"] = state
        summary = {"scenario": sc.name, "runs": runs, "complete": state == "complete", "state": state,
                   "seeds_done": [r["seed"] for r in runs],
                   "success": state == "complete" and all(r["status"] == "success" for r in runs)}
        if error is not None:
            summary["error"] = meta["error"] = error
        write_json(out / "summary.json", summary, default=float)     # first: the folder says what it holds
        write_json(out / "meta.json", meta)
        return summary

    def mark(state, error=None):
        try:
            finish(state, error)
        except OSError:                    # a folder that cannot take it: the original error is what matters
            pass

    touched = False
    try:
        touched = True
        _clear_out(out, present, keep=path)
        finish("running")
        write_text(out / "scenario.toml", text)
        meta["modules"] = mods = scenario_modules(sc, path.parent)
        _copy_modules(path.parent, out, mods)
        resolved = sc.model_dump(mode="json")
        if resolved["simulation"]["max_step"] is None and sim.method == "rk4":   # the value the run uses
            from .simulate import default_max_step

            resolved["simulation"]["max_step"] = default_max_step("rk4")
        write_json(out / "resolved.json", resolved, default=str)
        meta["versions"] = _versions()
        finish("running")
        for k, seed in enumerate(sim.seeds):
            cb = (lambda t, k=k: progress(k, t)) if progress else None
            res = simulate(system, sim.horizon, xp0=sc.initial.xp0, xr0=sc.initial.xr0, xc0=sc.initial.xc0,
                           seed=seed, method=sim.method, max_step=sim.max_step, rtol=sim.rtol, atol=sim.atol,
                           engine=sim.engine, store=sim.store, max_norm=sim.max_norm, progress=cb)
            f = res.save(out / "results" / f"seed_{seed}.npz")
            s = res.summary()
            s.update(seed=seed, file=str(f.relative_to(out)), engine=res.meta["engine"],
                     engine_info=res.meta.get("engine_info"),
                     max_tracking_error=res.meta["max_tracking_error"],
                     final_tracking_error=float(res.tracking_error_norm()[-1]))
            runs.append(s)
            finish("running")                     # the seeds done so far, on disk after every seed
            if echo:
                echo(s)
        summary = finish("complete")
        write_report(out)
    except OutputError:
        raise                                     # the folder could not be prepared: nothing written
    except KeyboardInterrupt:
        if touched and out.is_dir():              # from its first change on, the folder says it was interrupted
            mark("interrupted")
        raise RunInterrupted(out, (out / "summary.json").is_file() if touched else False,
                             [r["seed"] for r in runs]) from None
    except Exception as err:
        mark("failed", f"{type(err).__name__}: {err}")
        raise
    return summary
