"""Small studies for the tests of nqcs.studies: a two-state linear loop, one network, short horizons."""
import copy
import json
import math
from pathlib import Path

import numpy as np

SCENARIO = {
    "name": "tiny",
    "system": {"kind": "custom",
               "plant": {"kind": "linear", "A": [[0.0, 1.0], [-2.0, -1.0]], "B": [[0.0], [1.0]],
                         "C": [[1.0, 0.0], [0.0, 1.0]]},
               "controller": {"kind": "linear", "D": [[-1.0, -1.0]]}},
    "initial": {"xp0": [1.0, 0.0], "xr0": [0.0, 0.0]},
    "simulation": {"horizon": 1.0, "max_step": 0.01},
    "networks": [
        {"name": "a", "protocol": "tod", "timing": {"law": "uniform", "interval_max": 0.05, "delay_max": 0.01,
                                                   "interval_min": 0.02},
         "trigger": {"kind": "paper-etm", "gamma": 1.0, "rho": 0.2, "lambda_bar": 0.5},
         "nodes": [{"name": "y", "signals": ["yp", "yr"],
                    "quantizer": {"kind": "uniform", "error_bound": 0.1, "range": 10.0},
                    "zoom": {"mu0": 1.0, "omega": 0.9}},
                   {"name": "u", "signals": ["uc"]}]},
    ],
}


def study(**kw):
    """A study dict: the tiny scenario inline, a 3 x 2 grid, 2 replicates (12 runs) unless overridden."""
    doc = {"name": "tiny-study", "seed": 7, "replicates": 2, "base": copy.deepcopy(SCENARIO),
           "grid": {"networks[0].timing.interval_max": [0.03, 0.04, 0.05],
                    "networks[0].trigger.rho": [0.0, 0.2]}}
    doc.update(kw)
    return doc


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"


def toml_text(doc) -> str:
    """A document as TOML: every top-level key = an inline value (tables inline, arrays of tables inline)."""
    return "\n".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in doc.items()) + "\n"


def write_study(path, doc) -> Path:
    path = Path(path)
    path.write_text(toml_text(doc))
    return path


def comparable(df):
    """A store's rows without what depends on when and how fast they ran (wall time, storage time)."""
    out = df.drop(columns=[c for c in ("wall_s", "stored_at", "run") if c in df.columns])
    out = out.sort_values("key").reset_index(drop=True)
    out.attrs = {}
    return out[sorted(out.columns)]


def assert_same_rows(a, b):
    a, b = comparable(a), comparable(b)
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    for c in a.columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        same = [(u == v) or (isinstance(u, float) and isinstance(v, float) and np.isnan(u) and np.isnan(v))
                or (u is None and v is None) for u, v in zip(x, y)]
        assert all(same), (c, [(u, v) for u, v, s in zip(x, y, same) if not s][:3])
