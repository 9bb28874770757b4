"""Fuzzing scenario files: each is rejected with errors that name a field, or runs to a complete folder.

Never a traceback. Hypothesis mutates a valid scenario (values replaced by wrong types, NaN, inf,
negative, huge or empty ones; keys deleted or invented; names with rich markup, emoji codes, mathtext
or HTML), breaks the TOML text or its bytes. Every error names a field path (or the file, for text
that is not TOML or not UTF-8); a sample goes through the CLI (exit 2 and nothing written, or a
complete folder).
``make test`` runs a few hundred examples; ``make fuzz`` (``NQCS_FUZZ_EXAMPLES=10000``) many more.
"""
import copy
import json
import math
import os
import re

from hypothesis import HealthCheck, given, settings, strategies as st
from typer.testing import CliRunner

from nqcs.cli import app
from nqcs.scenario import ScenarioError, load_scenario, run_scenario
from studies_helpers import toml_text

N = int(os.environ.get("NQCS_FUZZ_EXAMPLES", "200"))

BASE = {
    "name": "fuzz",
    "system": {"kind": "custom",
               "plant": {"kind": "linear", "A": [[0.0, 1.0], [-2.0, -1.0]], "B": [[0.0], [1.0]],
                         "C": [[1.0, 0.0], [0.0, 1.0]]},
               "controller": {"kind": "linear", "D": [[-1.0, -1.0]]}},
    "initial": {"xp0": [1.0, 0.0], "xr0": [0.0, 0.0]},
    "simulation": {"horizon": 0.3, "max_step": 0.01, "seeds": [0], "store": "full"},
    "networks": [
        {"name": "a", "protocol": "tod", "timing": {"law": "uniform", "interval_max": 0.05, "delay_max": 0.01,
                                                   "interval_min": 0.02},
         "trigger": {"kind": "paper-etm", "gamma": 1.0, "rho": 0.2, "lambda_bar": 0.5,
                     "W": {"kind": "weighted", "omega": 0.2, "channels": ["eta", "c"]}},
         "nodes": [{"name": "y", "signals": ["yp", "yr"],
                    "quantizer": {"kind": "uniform", "error_bound": 0.1, "range": 10.0},
                    "zoom": {"mu0": 1.0, "omega": 0.9}}]},
        {"name": "b", "timing": {"law": "constant", "interval_max": 0.05, "delay_max": 0.05},
         "nodes": [{"name": "u", "signals": ["uc"]}]},
    ],
}

WEIRD = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e-300, 1e300, -1, 0, 2 ** 70, "", "x", "yp[9]",
                     True, [], [[]], {}, [1.0] * 50, [[1.0, 2.0, 3.0]], {"kind": "bogus"}, "module:nothing"]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10 ** 6), st.text(max_size=8),
    st.lists(st.floats(-1e3, 1e3), max_size=4))


#: Names a user may give that a renderer could read as markup: rich, emoji codes, matplotlib mathtext, HTML.
MARKUP_NAMES = ["net[/red]", "net[red]", "[bold]x[/bold]", ":smile:", "a$^$", "$x$", "<b>&amp;</b>", "[link=x]y"]

#: An error names the field (``networks[0].timing.delay_max``, ``simulation``) or, for text that is not a
#: TOML file in UTF-8, the file.
_KEY = r'(?:[\w-]+|"(?:[^"\\]|\\.)*")(?:\[\d+\])*'
FIELD = re.compile(rf"^(?:{_KEY}(?:\.{_KEY})*|\(top level\))(?: = |: |/)|^(?:not valid TOML|not a text file in UTF-8)")


def _paths(doc, prefix=()):
    """Every (path, value) in a nested document."""
    out = [(prefix, doc)] if prefix else []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for k, v in enumerate(doc):
            out += _paths(v, prefix + (k,))
    return out


def _set(doc, path, value, delete=False):
    obj = doc
    for k in path[:-1]:
        obj = obj[k]
    if delete:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


@st.composite
def scenario_bytes(draw):
    doc = json.loads(json.dumps(BASE))
    for _ in range(draw(st.integers(0, 3))):
        paths = _paths(doc)
        path, _ = draw(st.sampled_from(paths))
        action = draw(st.sampled_from(["replace", "replace", "delete", "invent", "markup-name"]))
        if action == "markup-name":
            names = [p for p, v in paths if p and p[-1] == "name" and isinstance(v, str)]
            if names:
                _set(doc, draw(st.sampled_from(names)), draw(st.sampled_from(MARKUP_NAMES)))
        elif action == "delete" and not isinstance(path[-1], int):
            _set(doc, path, None, delete=True)
        elif action == "invent":
            parent = doc
            for k in path[:-1]:
                parent = parent[k]
            if isinstance(parent, dict):
                parent[draw(st.sampled_from(["horizn", "extra", "omega2", "Seeds"]))] = copy.deepcopy(draw(WEIRD))
        else:
            _set(doc, path, copy.deepcopy(draw(WEIRD)))
    data = toml_text(doc).encode("utf-8")
    damage = draw(st.sampled_from(["none"] * 6 + ["truncate", "bytes", "latin1"]))
    if damage == "truncate":
        data = data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    elif damage == "bytes":
        k = draw(st.integers(0, max(len(data) - 1, 0)))
        data = data[:k] + bytes([draw(st.integers(0, 255))]) + data[k + 1:]
    elif damage == "latin1":
        data = data + "é".encode("latin-1")
    return data


@settings(max_examples=N, deadline=None, derandomize=not os.environ.get("NQCS_FUZZ_RANDOM"),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(scenario_bytes(), st.integers(0, 4))
def test_a_scenario_file_is_rejected_by_field_or_runs_to_a_complete_folder(tmp_path_factory, data, pick):
    d = tmp_path_factory.mktemp("fuzz")
    f = d / "s.toml"
    f.write_bytes(data)
    out = d / "out"
    via_cli = pick == 0                           # a fifth of the files through the command line
    try:
        load_scenario(f)
    except ScenarioError as err:
        assert err.errors and all(isinstance(e, str) and e.strip() for e in err.errors)
        unnamed = [e for e in err.errors if not FIELD.match(e)]
        assert not unnamed, f"errors that name no field: {unnamed}"
        if via_cli:
            for cmd in (["validate", str(f)], ["run", str(f), "--out", str(out)]):
                r = CliRunner().invoke(app, cmd)
                assert r.exit_code == 2 and r.exception is None or isinstance(r.exception, SystemExit), r.output
                assert r.exit_code == 2 and "Traceback" not in r.output, r.output
            assert not out.exists()                  # invalid input: nothing written
        return
    if via_cli:
        r = CliRunner().invoke(app, ["run", str(f), "--out", str(out)])
        assert r.exit_code in (0, 1) and "the run failed" not in r.output, r.output
        summary = json.loads((out / "summary.json").read_text())
    else:
        summary = run_scenario(f, out)
    assert summary["complete"] and (out / "report.html").is_file()
    for r in summary["runs"]:
        assert (out / r["file"]).is_file()
