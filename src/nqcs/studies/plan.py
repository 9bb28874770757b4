"""From a study file to its runs: axes expanded, every point validated, seeds spawned, keys computed.

A *point* is one combination of the grid and zip axes: the base scenario with those fields
set, validated like a scenario file (``nqcs validate``). A *run* is a point, a replicate
index and a seed; for ``kind = "masp"`` a run is one bisection at its point. Nothing here
simulates.

Seeds (``numpy.random.SeedSequence``, never a worker's state): replicate ``r`` of point ``p``
has the spawn key ``k = (r,)`` (``seeds = "common"``: the same random timing at every point,
so that points are compared on common random numbers) or ``k = (p, r)``
(``"independent"``). The simulation's seed is ``SeedSequence(study.seed, spawn_key=k + (0,))``
and the random axes are drawn from ``SeedSequence(study.seed, spawn_key=k + (1,))``.

A run's *key* is the SHA-256 of the canonical JSON (sorted keys, no spaces) of
``{"kind", "masp", "nqcs", "scenario", "seed"}``: the study kind and its bisection settings,
the nqcs version, the resolved scenario (every field, defaults included, with the values of
the run's axes) and the seed. Equal keys mean equal inputs, so a stored key is never run again.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field

import numpy as np

from .spec import (StudyError, assign, axis_length, axis_problems, axis_values, draw, expand, format_path, lookup,
                   parse_path, random_problems)

__all__ = ["Plan", "Point", "Run", "make_plan", "canonical", "fixed_part", "fixed_diff"]

#: Points whose errors are printed when a study is refused for invalid points.
_SHOWN = 5


def canonical(obj) -> str:
    """The JSON a key is computed over: sorted keys, no spaces (``inf`` written ``Infinity``)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_jsonable)


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, (tuple, set)):
        return list(v)
    raise TypeError(f"not JSON: {v!r}")


@dataclass(frozen=True)
class Point:
    index: int
    doc: dict                 # the scenario's tables, as a worker validates them
    params: dict              # column name -> value of every grid/zip axis
    resolved_json: str        # canonical JSON of the validated scenario (every field)
    model_key: str            # what the compiled model depends on (a worker builds each once)


@dataclass(frozen=True)
class Run:
    key: str
    index: int
    point: int
    replicate: int
    seed: tuple               # (entropy, spawn_key) of the simulation's SeedSequence
    overrides: tuple = ()     # ((path, value), ...) drawn by the random axes
    params: dict = field(default_factory=dict)
    model_key: str = ""


@dataclass
class Plan:
    loaded: object            # the LoadedStudy
    points: list
    runs: list
    skipped: list             # (params, [errors]) of the points left out with on_invalid = "skip"
    base_resolved: dict       # the base scenario after [set], every field (for the report)
    axes: dict                # {"grid": [...], "zip": [[...]], "random": [...]}: column names
    version: str
    spec_hash: str
    duplicates: int = 0       # runs of identical inputs (equal keys) planned once
    plan_hash: str = ""       # of the fixed part (see :func:`fixed_part`): rows of equal plan hashes belong together
    fixed: dict = field(default_factory=dict)

    @property
    def study(self):
        return self.loaded.study

    def context(self) -> dict:
        """What every worker needs besides its runs (picklable)."""
        st = self.study
        return {"kind": st.kind, "masp": st.masp.model_dump() if st.masp else None,
                "base_dir": str(self.loaded.base_dir), "version": self.version}


def _errors_of(err):
    from ..scenario import ScenarioError

    return err.errors if isinstance(err, (ScenarioError, StudyError)) else [str(err)]


def _resolve(doc, source, base_dir):
    from ..scenario import parse_scenario_doc

    sc, system = parse_scenario_doc(doc, source, base_dir=base_dir)
    return sc, system


def _model_part(resolved: dict) -> dict:
    """The fields the compiled model depends on: not the initial states, the seeds or what is stored."""
    out = {k: v for k, v in resolved.items() if k not in ("initial", "name", "description")}
    sim = dict(out.get("simulation", {}))
    for k in ("seeds", "store"):
        sim.pop(k, None)
    out["simulation"] = sim
    return out


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _count_text(grid_n, zip_n, reps) -> str:
    parts = [" x ".join(str(n) for n in grid_n) or "1"]
    if zip_n:
        parts.append("zip " + " x ".join(str(n) for n in zip_n))
    return f"grid {parts[0]}" + (f", {parts[1]}" if len(parts) > 1 else "") + f", replicates {reps}"


def make_plan(loaded) -> Plan:
    """Expand, validate and key every run of a study; raise :class:`StudyError` before anything runs."""
    from ..scenario import Scenario, ScenarioError, _format_errors

    from pydantic import ValidationError

    st = loaded.study
    src = loaded.source
    errs = list(loaded.pre_errors)
    base = loaded.base_doc
    if base is None:
        raise StudyError(src, errs)
    if not isinstance(base, dict):
        raise StudyError(src, errs + [f"{loaded.base_source}: expected a scenario table"])
    # [set]: fixed changes to the base
    set_paths = []                        # (the concrete path set, the [set] entry that sets it)
    for path, value in st.set.items():
        where = f'set."{path}"'
        try:
            for p in expand(base, parse_path(path)):
                base = assign(base, p, value)
                set_paths.append((format_path(p), where))
        except ValueError as err:
            errs.append(f"{where}: {err}")

    def whose(msg):
        """The [set] entry a problem of the base lies under (its value is the one at fault), else the base."""
        for fp, where in sorted(set_paths, key=lambda x: -len(x[0])):
            if msg.startswith(fp) and msg[len(fp):len(fp) + 1] in (":", " ", ".", "["):
                return where
        return loaded.base_source

    try:
        Scenario.model_validate(base)
    except ValidationError as err:
        errs += [f"{whose(e)}: {e}" for e in _format_errors(err)]
    except Exception as err:  # noqa: BLE001 - a base that is no table at all
        errs.append(f"{loaded.base_source}: {err}")

    def axis(where, path, spec, problems):
        out = problems(where, spec)
        try:
            concrete = expand(base, parse_path(path)) if isinstance(base, dict) else []
        except ValueError as err:
            out.append(f"{where}: {err}")
            concrete = []
        errs.extend(out)
        return concrete

    grid = [(path, axis(f'grid."{path}"', path, spec, axis_problems), spec) for path, spec in st.grid.items()]
    zips = []
    for g, group in enumerate(st.zip):
        if not group:
            errs.append(f"zip[{g}] = {{}}: an empty group plans no runs; give at least one axis")
            continue
        zips.append([(path, axis(f'zip[{g}]."{path}"', path, spec, axis_problems), spec) for path, spec in group.items()])
    rnd = [(path, axis(f'random."{path}"', path, spec, random_problems), spec) for path, spec in sorted(st.random.items())]
    seen = []                     # (concrete path, the axis that sets it): no field set twice, or inside another
    for kind, items in [("grid", grid)] + [(f"zip[{g}]", z) for g, z in enumerate(zips)] + [("random", rnd)]:
        for path, concrete, _ in items:
            for c in concrete:
                for c2, who in seen:
                    n = min(len(c), len(c2))
                    if c[:n] == c2[:n] and who != f'{kind}."{path}"':
                        what = "sets" if len(c) == len(c2) else "lies inside" if len(c) > len(c2) else "contains"
                        errs.append(f'{kind}."{path}": {format_path(c)} {what} {format_path(c2)}, which {who} sets')
                        break
                seen.append((c, f'{kind}."{path}"'))
    if st.kind == "masp":
        names = [lookup(n, ("name",)) for n in (base.get("networks") or [])] if isinstance(base, dict) else []
        for k, n in enumerate(st.masp.networks or []):
            if n not in names:
                errs.append(f"masp.networks[{k}] = {n!r}: no such network (networks: {', '.join(map(str, names))})")
    if errs:
        raise StudyError(src, errs)
    # the count first, from the axes' lengths (an axis of 10^6 points is refused without being made)
    grid_n = [axis_length(spec) for _, _, spec in grid]
    zip_n = []
    for g, z in enumerate(zips):
        lens = {path: axis_length(spec) for path, _, spec in z}
        if len(set(lens.values())) > 1:
            errs.append(f"zip[{g}]: its axes advance together and need equal lengths, got "
                        + ", ".join(f'"{p}": {n}' for p, n in lens.items()))
        zip_n.append(max(lens.values()))
    if errs:
        raise StudyError(src, errs)
    n_points = math.prod(grid_n) * math.prod(zip_n)
    n_runs = n_points * st.replicates
    how = _count_text(grid_n, zip_n, st.replicates)
    if n_runs > st.max_runs:
        extra = (f"; each run of a masp study is a bisection of up to {st.masp.max_iter + 2} simulations"
                 if st.kind == "masp" else "")
        raise StudyError(src, [f"(plan): the study plans {n_runs:,} runs ({how}), more than max_runs = "
                               f"{st.max_runs:,}{extra}; shorten the axes, or raise max_runs if you mean it"])
    # every point, validated as a scenario
    points, skipped, bad = [], [], []
    g_vals = [axis_values(spec) for _, _, spec in grid]
    z_vals = [[axis_values(spec) for _, _, spec in z] for z in zips]
    combos = itertools.product(*(g_vals + [list(zip(*zv)) for zv in z_vals]))
    base_resolved = None
    short = []                               # masp: the points whose horizon is shorter than masp.window
    for combo in combos:
        doc, params = base, {}
        for (path, concrete, _), v in zip(grid, combo[:len(grid)]):
            for c in concrete:
                doc = assign(doc, c, v)
            params[path] = v
        for z, vs in zip(zips, combo[len(grid):]):
            for (path, concrete, _), v in zip(z, vs):
                for c in concrete:
                    doc = assign(doc, c, v)
                params[path] = v
        label = ", ".join(f"{k} = {v!r}" for k, v in params.items()) or "the base scenario"
        try:
            sc, _ = _resolve(doc, f"point {len(points) + len(skipped)}", loaded.base_dir)
        except ScenarioError as err:
            (bad if st.on_invalid == "refuse" else skipped).append((params, label, _errors_of(err)))
            continue
        resolved = sc.model_dump(mode="python")
        if base_resolved is None:
            base_resolved = resolved
        if st.kind == "masp" and sc.simulation.horizon < st.masp.window:
            short.append((label, sc.simulation.horizon))
        points.append(Point(index=len(points), doc=doc, params=params, resolved_json=canonical(resolved),
                            model_key=_sha(canonical(_model_part(resolved)))))
    if short:
        label, h = short[0]
        more = f" (and {len(short) - 1} more point(s))" if len(short) > 1 else ""
        raise StudyError(src, [f"masp.window = {st.masp.window:g}: longer than simulation.horizon = {h:g} of point "
                               f"({label}){more}; the tracking test looks at max |eta| over the last window time "
                               "units of a run: give window <= horizon"])
    if bad:
        lines = [f"(plan): {len(bad)} of the {n_points:,} points ({how}: {n_runs:,} runs) are not valid "
                 "scenarios; fix the axes, or set on_invalid = \"skip\" to leave them out"]
        for params, label, e in bad[:_SHOWN]:
            lines += [f"point ({label}): {x}" for x in e]
        if len(bad) > _SHOWN:
            lines.append(f"(plan): ... and {len(bad) - _SHOWN} more invalid points")
        raise StudyError(src, lines)
    if not points:
        e = skipped[0][2] if skipped else []
        raise StudyError(src, [f"(plan): every one of the {n_points:,} points is invalid, so the study plans 0 runs "
                               f"({how})"] + [f"point ({skipped[0][1]}): {x}" for x in e])
    # runs: replicates, seeds, random axes, keys
    from .. import __version__ as version

    masp = st.masp.model_dump() if st.masp else None
    head = f'{{"kind":{canonical(st.kind)},"masp":{canonical(masp)},"nqcs":{canonical(version)},"scenario":'
    rnd_concrete = [(path, concrete, spec) for path, concrete, spec in rnd]
    model_random = any(c[0] != "initial" for _, concrete, _ in rnd_concrete for c in concrete)
    runs, keys, duplicates = [], set(), 0
    for pt in points:
        resolved = json.loads(pt.resolved_json) if rnd_concrete else None
        for r in range(st.replicates):
            sk = (r,) if st.seeds == "common" else (pt.index, r)
            seed = (st.seed, sk + (0,))
            overrides, params, scen, mkey = (), dict(pt.params), pt.resolved_json, pt.model_key
            if rnd_concrete:
                rng = np.random.default_rng(np.random.SeedSequence(st.seed, spawn_key=sk + (1,)))
                res_r, ov = resolved, []
                for path, concrete, spec in rnd_concrete:
                    for c in concrete:
                        try:
                            v = draw(spec, rng, lookup(res_r, c))
                        except ValueError as err:
                            raise StudyError(src, [f'random."{path}": {format_path(c)} {err}']) from None
                        ov.append((c, v))
                        res_r = assign(res_r, c, v)
                        if isinstance(v, list):
                            params.update({f"{format_path(c)}[{k}]": x for k, x in enumerate(v)})
                        else:
                            params[format_path(c)] = v
                overrides, scen = tuple(ov), canonical(res_r)
                if model_random:
                    mkey = _sha(canonical(_model_part(res_r)))
            seed_json = canonical({"entropy": seed[0], "spawn_key": list(seed[1])})
            key = _sha(head + scen + ',"seed":' + seed_json + "}")
            if key in keys:                  # identical inputs (an axis value given twice): one run
                duplicates += 1
                continue
            keys.add(key)
            runs.append(Run(key=key, index=len(runs), point=pt.index, replicate=r, seed=seed, overrides=overrides,
                            params=params, model_key=mkey))
    axes = {"grid": [p for p, _, _ in grid], "zip": [[p for p, _, _ in z] for z in zips],
            "random": [p for p, _, _ in rnd]}
    spec_hash = _sha(canonical({"study": st.model_dump(mode="json"), "base": base_resolved, "nqcs": version}))
    concrete = [c for items in [grid] + zips + [rnd] for _, cs, _ in items for c in cs]
    fixed = fixed_part(st, json.loads(points[0].resolved_json), concrete, version)
    return Plan(loaded=loaded, points=points, runs=runs, skipped=[(p, e) for p, _, e in skipped],
                base_resolved=base_resolved, axes=axes, version=version, spec_hash=spec_hash, duplicates=duplicates,
                plan_hash=_sha(canonical(fixed)), fixed=fixed)


#: What stands for an axis's field in :func:`fixed_part`.
AXIS = "<axis>"


def fixed_part(st, resolved: dict, axis_paths, version: str) -> dict:
    """The part of a study that every run shares: the resolved base scenario after ``[set]`` (every field,
    defaults included; the fields the axes set are ``"<axis>"``), the kind and its options, the seeds and
    the nqcs version. Its hash (``plan_hash``) is stored with every row: rows of another plan (another
    base, ``[set]``, seed or nqcs version) are not rows of this study, whatever their parameter columns say.
    Editing the axes or the replicates keeps the plan hash (the runs that are new are added).
    """
    base = resolved
    for c in axis_paths:
        base = assign(base, c, AXIS)
    return {"base": base, "kind": st.kind, "masp": st.masp.model_dump(mode="json") if st.masp else None,
            "seed": st.seed, "seeds": st.seeds, "nqcs": version}


def fixed_diff(a, b, where=(), out=None, limit=6) -> list:
    """The paths (``base.networks[0].timing.interval_min``) at which two fixed parts differ (at most ``limit``)."""
    out = [] if out is None else out
    if len(out) >= limit:
        return out
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            fixed_diff(a.get(k), b.get(k), where + (k,), out, limit)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for k, (x, y) in enumerate(zip(a, b)):
            fixed_diff(x, y, where + (k,), out, limit)
    elif canonical(a) != canonical(b) and len(out) < limit:
        out.append(format_path(where) or "(all)")
    return out
