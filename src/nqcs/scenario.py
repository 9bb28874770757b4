"""Scenario files: the whole model, its simulation and its seeds in one TOML file.

A scenario has five tables (see ``examples/*.toml`` for complete files)::

    name = "paper-fig1-rr"
    [system]            # kind = "robot-arms" | "batch-reactor" | "custom"
    [initial]           # xp0, xr0, (xc0)
    [[networks]]        # name, protocol, tau0, [networks.timing], [networks.trigger], [[networks.nodes]]
    [simulation]        # horizon, max_step, engine, store, seeds, max_norm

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
import math
import platform
import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictInt, ValidationError, field_validator

__all__ = ["Scenario", "ScenarioError", "load_scenario", "parse_scenario", "parse_scenario_doc", "build_system",
           "run_scenario"]


class ScenarioError(ValueError):
    """An invalid scenario; ``errors`` lists ``"path: problem"`` strings, one per problem."""

    def __init__(self, source: str, errors: list[str]):
        self.source = source
        self.errors = list(errors)
        super().__init__(f"{source}: {len(errors)} problem(s)\n" + "\n".join(f"  {e}" for e in self.errors))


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
    max_step: _Num = Field(1e-3, gt=0)
    engine: Literal["auto", "fast", "reference"] = "auto"
    store: Union[Literal["full", "events"], Annotated[StrictInt, Field(ge=1)]] = "full"
    seeds: list[Annotated[StrictInt, Field(ge=0)]] = Field(default_factory=lambda: [0], min_length=1)
    max_norm: _Num = Field(1e8, gt=0)

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, v):
        dup = sorted({x for x in v if v.count(x) > 1})
        if dup:
            raise ValueError(f"seed(s) {dup} given more than once (each seed is one run and one results file)")
        return v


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


def _path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif isinstance(part, str) and (part in _TAGS or part.startswith(("function-", "literal[", "union["))):
            continue   # a union's tag, not a field
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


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


def _section_problems(doc) -> list[str]:
    """Beside schema errors elsewhere: the cross-field problems of every section that is itself well formed.

    A wrong horizon does not make a delay above its interval or an initial state of the wrong length
    meaningless, so these are reported in the same pass (docs: one pass where later problems still mean
    something). Sections that do not validate on their own are left to their schema errors.
    """
    out = []
    if not isinstance(doc, dict):
        return out
    nets = doc.get("networks")
    for i, n in enumerate(nets if isinstance(nets, list) else []):
        t = n.get("timing") if isinstance(n, dict) else None
        try:
            out.extend(_check_timing(i, TimingSpec.model_validate(t)))
        except (ValidationError, TypeError, ValueError):
            pass
    try:
        sysd = doc.get("system")
        if isinstance(sysd, dict) and sysd.get("kind") == "custom":
            spec = CustomSystemSpec.model_validate(sysd)
            plant = _plant_from(spec.plant, "system.plant", "plant")
            ref = _plant_from(spec.reference, "system.reference", "reference") if spec.reference else plant
            ini = InitialSpec.model_validate(doc.get("initial"))
            for key, n in (("xp0", plant.n_states), ("xr0", ref.n_states)):
                v = getattr(ini, key)
                if len(v) != n:
                    out.append(f"initial.{key} = {v!r}: has length {len(v)}, expected {n}")
    except (ValidationError, ScenarioError, TypeError, ValueError):
        pass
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


def _import(ref: str, path: str):
    """``module:function``, the module looked up next to the scenario file first, then on ``sys.path``."""
    import sys

    if not isinstance(ref, str) or ":" not in ref:
        raise ScenarioError("scenario", [f"{path} = {ref!r}: expected 'module:function'"])
    mod, _, fn = ref.partition(":")
    base = _BASE_DIR.get()
    added = base is not None and str(base) not in sys.path
    if added:
        sys.path.insert(0, str(base))
    try:
        obj = getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as err:
        where = f" (looked next to the scenario, in {base}, and on sys.path)" if base is not None else ""
        raise ScenarioError("scenario", [f"{path} = {ref!r}: cannot import it ({err}){where}"]) from None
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


def _arm_of(i, n) -> int:
    """The robot arm (0 or 1) whose signals network ``n`` carries; ScenarioError if not exactly one."""
    arms = set()
    for nd in n.nodes:
        for sig in nd.signals:
            m = _ARM_SIGNAL.match(sig)
            if m is None:
                raise ScenarioError("scenario", [f"networks[{i}].trigger.kind = 'robot-arms-etm': cannot tell the arm "
                                                 f"of signal {sig!r} (use e.g. 'yp[0]', 'yp.q11', 'uc[1]', 'uc.u2')"])
            y_idx, y_arm, u_idx, u_arm = m.groups()
            arms.add(int(y_idx) // 2 if y_idx is not None else int(y_arm) - 1 if y_arm is not None
                     else int(u_idx) if u_idx is not None else int(u_arm) - 1)
    if len(arms) != 1 or not arms <= {0, 1}:
        raise ScenarioError("scenario", [
            f"networks[{i}].trigger.kind = 'robot-arms-etm': the example's ETM constants belong to one arm, but "
            f"network '{n.name}' carries signals of arm(s) {sorted(a + 1 for a in arms)}; give a 'paper-etm' with "
            "your own constants instead"])
    return arms.pop()


def _arms_trigger(i, n, nodes, params):
    """The example's ETM for the arm network ``n`` carries, from that network's own quantizers and zooms."""
    from .examples import robot_arms as ra
    from .triggers import PaperETM

    t = n.trigger
    if t.omega is not None and t.W != "example-text":
        raise ScenarioError("scenario", [f"networks[{i}].trigger.omega = {t.omega!r}: omega weighs the errors of the "
                                         "example-text W only; remove it or set W = 'example-text'"])
    arm = _arm_of(i, n)
    q = [nd for nd in nodes if nd.quantizer is not None]
    n_max = max((nd.quantizer.constants(len(nd.signals))[1] for nd in q), default=0.0)
    om_max = max((nd.zoom.omega for nd in q), default=0.0)
    try:
        k_ = ra.etm_constants(n.protocol, t.rho_fraction, params, w_omega=t.omega, error_bound=n_max,
                              zoom_omega=om_max)[arm]
    except ValueError as err:
        raise ScenarioError("scenario", [f"networks[{i}].trigger.omega: {err}"]) from None
    return PaperETM(gamma=k_["gamma0"], rho=k_["rho"], lambda_bar=k_["lambda_bar"], W=ra.example_w(t.W, k_["omega"]))


def build_system(sc: Scenario):
    """The :class:`~nqcs.NetworkedSystem` of a validated scenario (raises :class:`ScenarioError`)."""
    from .examples import batch_reactor as br
    from .examples import robot_arms as ra
    from .networks import Network, NetworkedSystem, Node
    from .quantizers import UniformQuantizer, Zoom
    from .systems import System
    from .timing import Constant, Trace, Uniform
    from .triggers import NormW, PaperETM, TimeTriggered, WeightedW

    s = sc.system
    pre, skip = [], set()          # problems found before building: the network is skipped, the others built
    for i, n in enumerate(sc.networks):
        e = _check_timing(i, n.timing)
        if n.tau0 > n.timing.interval_max:
            e.append(f"networks[{i}].tau0 = {n.tau0!r}: must lie in [0, interval_max] = [0, "
                     f"{n.timing.interval_max!r}]")
        if isinstance(n.trigger, ArmsETMSpec) and not isinstance(s, RobotArmsSpec):
            e.append(f"networks[{i}].trigger.kind = 'robot-arms-etm': only for system.kind = 'robot-arms'")
        if e:
            pre.extend(e)
            skip.add(i)
    if isinstance(s, RobotArmsSpec):
        params = ra.Params(a=tuple(s.a), c=tuple(s.c), b=tuple(map(tuple, s.b)), uf_amplitude=s.uf_amplitude,
                           uf_frequency=s.uf_frequency)
        plant, ctrl, ref, ff = ra.plant(params), ra.controller(params), None, ra.feedforward(params)
    elif isinstance(s, BatchReactorSpec):
        plant, ctrl, ref = br.plant(), br.controller(), None
        ff = System.static_gain(np.zeros((2, 4)), name="no feedforward")
    else:
        plant = _plant_from(s.plant, "system.plant", "plant")
        ref = _plant_from(s.reference, "system.reference", "reference") if s.reference is not None else None
        ctrl = _controller_from(s.controller, "system.controller", plant.n_outputs)
        n_r = (ref or plant).n_states
        if s.feedforward is None:
            ff = None
        elif isinstance(s.feedforward, GainFeedforwardSpec):
            K = np.atleast_2d(np.asarray(s.feedforward.K, dtype=float))
            if K.shape != (plant.n_inputs, n_r):
                raise ScenarioError("scenario", [f"system.feedforward.K: shape {K.shape}, expected "
                                                 f"({plant.n_inputs}, {n_r}) (u_f = K x_r)"])
            try:
                ff = System.static_gain(K, name="feedforward", **_names(s.feedforward))
            except (ValueError, TypeError) as err:
                raise ScenarioError("scenario", [f"system.feedforward: {err}"]) from None
        else:
            ff = System(n_states=0, n_inputs=n_r, n_outputs=plant.n_inputs,
                        output=_import(s.feedforward.output, "system.feedforward.output"),
                        params=_params(s.feedforward.params), name="feedforward", **_names(s.feedforward))
    nets, errs = [], list(pre)
    first = {}
    for i, n in enumerate(sc.networks):
        if n.name in first:
            errs.append(f"networks[{i}].name = {n.name!r}: already the name of networks[{first[n.name]}]")
        first.setdefault(n.name, i)
    for i, n in enumerate(sc.networks):
        if i in skip:
            continue
        t = n.timing
        try:
            if t.law == "constant":
                law = Constant(period=t.interval, delay=t.delay)
            elif t.law == "uniform":
                law = Uniform()
            else:
                law = Trace(t.intervals, t.delays, repeat=t.repeat)
            nodes = []
            for k, nd in enumerate(n.nodes):
                q = None if isinstance(nd.quantizer, NoQuantizerSpec) else \
                    UniformQuantizer(error_bound=nd.quantizer.error_bound, range=nd.quantizer.range)
                nodes.append(Node(nd.name, tuple(nd.signals), q, Zoom(mu0=nd.zoom.mu0, omega=nd.zoom.omega,
                                                                      mu_min=nd.zoom.mu_min,
                                                                      zoom_out=nd.zoom.zoom_out)))
            if isinstance(n.trigger, TimeTriggerSpec):
                trig = TimeTriggered()
            elif isinstance(n.trigger, ETMSpec):
                w = n.trigger.W
                W = WeightedW(w.omega, tuple(w.channels)) if isinstance(w, WeightedWSpec) else NormW(tuple(w))
                trig = PaperETM(gamma=n.trigger.gamma, rho=n.trigger.rho, lambda_bar=n.trigger.lambda_bar, W=W)
            else:
                trig = _arms_trigger(i, n, nodes, params)
            nets.append(Network(n.name, nodes, T=t.interval_max, Delta=t.delay_max, eps=t.interval_min, timing=law,
                                protocol=n.protocol, trigger=trig, tau0=n.tau0))
        except ScenarioError as err:             # every network is checked: all problems in one pass
            errs.extend(err.errors)
        except (ValueError, TypeError) as err:
            errs.append(f"networks[{i}]: {err}")
    if errs:
        raise ScenarioError("scenario", errs)
    try:
        return NetworkedSystem(plant=plant, controller=ctrl, networks=nets, reference=ref, feedforward=ff,
                               name=sc.name)
    except (ValueError, TypeError) as err:
        msg = str(err)
        m = re.match(r"network '([^']+)', node '([^']+)'", msg)
        if m:
            i = [n.name for n in sc.networks].index(m.group(1))
            k = [nd.name for nd in sc.networks[i].nodes].index(m.group(2))
            raise ScenarioError("scenario", [f"networks[{i}].nodes[{k}].signals: {msg}"]) from None
        raise ScenarioError("scenario", [f"system: {msg}"]) from None


def _check_initial(sc: Scenario, system) -> list[str]:
    errs = []
    dims = {"xp0": system.plant.n_states, "xr0": system.reference.n_states, "xc0": system.controller.n_states}
    for key, n in dims.items():
        v = getattr(sc.initial, key)
        if v is None and n == 0:
            continue
        if v is None:
            errs.append(f"initial.{key}: required, missing (length {n})")
        elif len(v) != n:
            errs.append(f"initial.{key} = {v!r}: has length {len(v)}, expected {n}")
        else:
            errs.extend(f"initial.{key}[{k}] = {x!r}: must be finite" for k, x in enumerate(v) if not math.isfinite(x))
    return errs


_OPTION_PATHS = {"t_final": "simulation.horizon", "max_step": "simulation.max_step",
                 "max_norm": "simulation.max_norm", "store": "simulation.store", "engine": "simulation.engine"}


def _check_run(sc: Scenario, system) -> list[str]:
    """What ``simulate`` would refuse, found now: its one definition of the options, and the memory a run needs."""
    from .compile import compile_model
    from .simulate import _available_memory, _store_every, check_options, memory_estimate

    sim = sc.simulation
    errs = []
    for name, msg in check_options(t_final=sim.horizon, max_step=sim.max_step, max_norm=sim.max_norm, store=sim.store,
                                   engine=sim.engine, seeds=list(sim.seeds)):
        path = _OPTION_PATHS.get(name) or ("simulation." + name if name.startswith("seeds[") else name)
        errs.append(f"{path}: {msg.replace('t_final=', 'horizon=')}")
    for i, n in enumerate(sc.networks):
        t = n.timing
        if t.law == "trace" and not t.repeat and t.intervals:
            last = max(t.intervals[0] - n.tau0, 0.0) + sum(t.intervals[1:])
            if last < sim.horizon:
                errs.append(f"networks[{i}].timing.intervals: the trace ends at t = {last!r}, before horizon = "
                            f"{sim.horizon!r}; give a longer trace or repeat = true")
    if not errs and system is not None:
        try:
            model = compile_model(system)       # calls the user's functions once: a wrong shape shows here
        except Exception as err:  # noqa: BLE001 - whatever a user function raises is a problem of the file
            return [f"system: {type(err).__name__}: {err}"]
        est = memory_estimate(model, sim.horizon, _store_every(sim.store),
                              "reference" if sim.engine == "reference" else "fast")
        avail = 0.8 * _available_memory()
        if est["bytes"] > avail:
            errs.append(f"simulation: a run needs about {est['bytes'] / 2 ** 30:.3g} GiB ({est['samples']:.4g} sampling "
                        f"instants over horizon = {sim.horizon!r}), more than the {avail / 2 ** 30:.3g} GiB available; "
                        "shorten the horizon, enlarge the smallest interval, or set store = 'events'")
    return errs


def parse_scenario(text: str, source: str = "scenario", base_dir=None):
    """Validate TOML text; return ``(Scenario, NetworkedSystem)`` or raise :class:`ScenarioError`.

    ``base_dir``: the folder ``module:function`` references are imported from first (the scenario's own).
    """
    token = _BASE_DIR.set(None if base_dir is None else Path(base_dir).resolve())
    try:
        return _parse(text, source)
    finally:
        _BASE_DIR.reset(token)


def _parse(text, source):
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(source, [f"not valid TOML: {err}"]) from None
    return _parse_doc(doc, source)


def parse_scenario_doc(doc: dict, source: str = "scenario", base_dir=None, *, run_checks: bool = True):
    """Validate a scenario already read into a dict (TOML's tables); as :func:`parse_scenario`.

    Used by :mod:`nqcs.studies`, which changes fields of a base scenario before validating each point.
    ``run_checks=False`` leaves out what :func:`simulate` checks again when it runs (the initial states,
    the run options, the memory a run needs, a first call of the user's functions): a study's worker
    builds a point that its plan has validated in full.
    """
    token = _BASE_DIR.set(None if base_dir is None else Path(base_dir).resolve())
    try:
        return _parse_doc(doc, source, run_checks)
    finally:
        _BASE_DIR.reset(token)


def _parse_doc(doc, source, run_checks=True):
    try:
        sc = Scenario.model_validate(doc)
    except ValidationError as err:
        errs = _format_errors(err)
        raise ScenarioError(source, errs + [e for e in _section_problems(doc) if e not in errs]) from None
    try:
        system = build_system(sc)
    except ScenarioError as err:
        # the run options do not depend on the system: report them in the same pass
        raise ScenarioError(source, err.errors + _check_run(sc, None)) from None
    errs = _check_initial(sc, system) + _check_run(sc, system) if run_checks else []
    if errs:
        raise ScenarioError(source, errs)
    return sc, system


def load_scenario(path):
    """Read and validate a scenario file; return ``(Scenario, NetworkedSystem)``."""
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
    return parse_scenario(text, str(path), base_dir=path.parent)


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


def prepare_out(out, overwrite: bool = False) -> Path:
    """Check (and, with ``overwrite``, clear what a run owns in) the output folder; raise :class:`OutputError`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, not a folder")
    if out.is_dir():
        owned = ([out / f for f in RUN_FILES] + sorted((out / "results").glob("seed_*.npz"))
                 + sorted(out.glob(".*.part")) + sorted((out / "results").glob(".*.part")))   # left by a killed run
        present = [f for f in owned if f.exists()]
        for f in present:
            if f.is_dir():
                raise OutputError(f"--out {out}: {f.relative_to(out)} is a folder where the run writes a file; "
                                  "remove it or choose another folder")
        others = [f for f in out.iterdir() if f not in owned and f.name != "results"]
        if present or others:
            if not overwrite:
                raise OutputError(f"--out {out}: the folder is not empty ({len(present) + len(others)} entries, e.g. "
                                  f"{(present + others)[0].name}); pass --overwrite to replace a previous run's "
                                  "files, or choose another folder")
            for f in present:
                f.unlink()
    try:
        (out / "results").mkdir(parents=True, exist_ok=True)
        probe = out / ".nqcs-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise OutputError(f"--out {out}: cannot write there ({err.strerror})") from None
    return out


def run_scenario(path, out, *, progress=None, echo=None, overwrite: bool = False) -> dict:
    """Simulate a scenario file (every seed) and write the run folder; returns the summary.

    The folder holds ``scenario.toml`` (the file as given), ``resolved.json`` (every parameter,
    defaults included), ``meta.json`` (versions, seeds, engine), ``results/seed_<k>.npz``,
    ``summary.json`` and ``report.html``. ``progress(k, t)`` is called with the seed index and
    the simulated time. Every file is written atomically; ``summary.json`` says ``"complete":
    true`` only once every seed ran, and an interrupted run (Ctrl-C) leaves ``"complete": false``
    with the seeds that finished. A folder with files in it is refused unless ``overwrite``.
    """
    from .fileio import write_json, write_text
    from .report import write_report
    from .simulate import simulate

    path = Path(path)
    sc, system = load_scenario(path)              # raises before anything is written
    text = path.read_bytes().decode("utf-8")
    out = prepare_out(out, overwrite)
    write_text(out / "scenario.toml", text)
    write_json(out / "resolved.json", sc.model_dump(mode="json"), default=str)
    sim = sc.simulation
    runs = []
    meta = {"scenario": sc.name, "source": str(path), "seeds": list(sim.seeds), "versions": _versions(),
            "engines": []}

    def finish(state):
        meta["engines"] = sorted({r["engine"] for r in runs})
        meta["engine_info"] = {str(r["seed"]): r.get("engine_info") for r in runs}
        meta["state"] = state
        write_json(out / "meta.json", meta)
        summary = {"scenario": sc.name, "runs": runs, "complete": state == "complete", "state": state,
                   "seeds_done": [r["seed"] for r in runs],
                   "success": state == "complete" and all(r["status"] == "success" for r in runs)}
        write_json(out / "summary.json", summary, default=float)
        return summary

    finish("running")
    try:
        for k, seed in enumerate(sim.seeds):
            cb = (lambda t, k=k: progress(k, t)) if progress else None
            res = simulate(system, sim.horizon, xp0=sc.initial.xp0, xr0=sc.initial.xr0, xc0=sc.initial.xc0,
                           seed=seed, max_step=sim.max_step, engine=sim.engine, store=sim.store, max_norm=sim.max_norm,
                           progress=cb)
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
    except KeyboardInterrupt:
        finish("interrupted")
        raise
    except Exception:
        finish("failed")
        raise
    return summary
