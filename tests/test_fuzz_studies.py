"""Fuzzing study files: each is refused with errors that name a field, or plans and runs to a complete store.

Never a traceback. Hypothesis mutates a valid study (values replaced by wrong types, NaN, inf, negative,
huge or empty ones; keys deleted or invented; axes pointed at fields that do not exist), breaks the TOML
text or its bytes. Valid ones with a small plan are swept into a store (in this process); a plan above
``max_runs`` is refused with its count. ``make test`` runs a few hundred examples; ``make fuzz``
(``NQCS_FUZZ_EXAMPLES=10000``) many more.
"""
import copy
import json
import os

from hypothesis import HealthCheck, given, settings, strategies as st

from nqcs.studies import StudyError, load_study, plan_study, sweep
from studies_helpers import study, toml_text
from test_fuzz_scenarios import WEIRD, _paths, _set

N = int(os.environ.get("NQCS_FUZZ_EXAMPLES", "200"))

BASE = study(replicates=1, grid={"networks[0].timing.interval_max": [0.04, 0.05]},
             zip=[{"networks[0].trigger.rho": [0.1, 0.2]}],
             random={"initial.xp0": {"uniform": {"low": [0.5, -0.1], "high": [1.0, 0.1]}}})
BASE["base"]["simulation"]["horizon"] = 0.3
AXIS_KEYS = ["networks[0].timing.interval_max", "networks[9].timing.interval_max", "networks[*].nodes[*].name",
             "networks[0].timing.nothing", "simulation", "system.kind", "initial.xp0[1]", "x..y", "", "networks[0]",
             "simulation.seeds", "networks[*].timing.delay_max"]
AXES = st.one_of(WEIRD, st.sampled_from([{"linspace": [0.01, 0.05, 3]}, {"logspace": [0.01, 0.05, 10 ** 6]},
                                         {"linspace": [0.0, 1.0, 0]}, {"logspace": [-1.0, 1.0, 2]}, {"values": []},
                                         {"normal": {"mean": 0.0, "std": 1.0}}, {"choice": []}, [0.03], []]))


@st.composite
def study_bytes(draw):
    doc = json.loads(json.dumps(BASE))
    for _ in range(draw(st.integers(0, 3))):
        action = draw(st.sampled_from(["replace", "replace", "delete", "invent", "axis", "axis"]))
        if action == "axis":
            table = draw(st.sampled_from(["grid", "random", "set"]))
            if isinstance(doc.setdefault(table, {}), dict):          # (an earlier step may have replaced it)
                doc[table][draw(st.sampled_from(AXIS_KEYS))] = copy.deepcopy(draw(AXES))
            continue
        path, _ = draw(st.sampled_from(_paths(doc)))
        if action == "delete" and not isinstance(path[-1], int):
            _set(doc, path, None, delete=True)
        elif action == "invent":
            parent = doc
            for k in path[:-1]:
                parent = parent[k]
            if isinstance(parent, dict):
                parent[draw(st.sampled_from(["replicate", "extra", "grids", "Seed"]))] = copy.deepcopy(draw(WEIRD))
        else:
            _set(doc, path, copy.deepcopy(draw(WEIRD)))
    data = toml_text(doc).encode("utf-8")
    damage = draw(st.sampled_from(["none"] * 6 + ["truncate", "bytes"]))
    if damage == "truncate":
        data = data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    elif damage == "bytes":
        k = draw(st.integers(0, max(len(data) - 1, 0)))
        data = data[:k] + bytes([draw(st.integers(0, 255))]) + data[k + 1:]
    return data


@settings(max_examples=N, deadline=None, derandomize=not os.environ.get("NQCS_FUZZ_RANDOM"),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(study_bytes())
def test_a_study_file_is_refused_by_field_or_runs_to_a_complete_store(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("fuzz")
    f = d / "s.toml"
    f.write_bytes(data)
    try:
        plan = plan_study(f)
    except StudyError as err:
        assert err.errors and all(isinstance(e, str) and e.strip() for e in err.errors)
        assert all(":" in e for e in err.errors)          # "path: problem" (or "path = value: problem")
        text = "\n".join(err.errors)
        if "more than max_runs" in text:
            assert "the study plans" in text and "runs (" in text
        return
    assert 1 <= len(plan.runs) <= plan.study.max_runs
    if len(plan.runs) > 8 or plan.study.kind == "masp":
        return                                           # valid and planned; running it says nothing new
    s = sweep(plan, d / "runs.sqlite", workers=1)
    assert s.complete
    df = load_study(d / "runs.sqlite")
    assert len(df) == len(plan.runs) and set(df["status"]) <= {"success", "diverged", "error"}


def test_extreme_but_valid_studies_are_refused_before_anything_runs(tmp_path):
    import pytest

    for axis, want in (({"linspace": [0.01, 0.05, 10 ** 6]}, "plans 1,000,000 runs"),
                       ([], "an empty axis plans no runs"),
                       ({"linspace": [0.01, 0.05, 0]}, "an empty axis (0 values) plans no runs")):
        with pytest.raises(StudyError, match=want.replace("(", r"\(").replace(")", r"\)")):
            plan_study(study(replicates=1, grid={"networks[0].timing.interval_max": axis}))
    with pytest.raises(StudyError, match=r"networks\[0\]\.timing\.nothing: unknown key 'nothing'"):
        plan_study(study(grid={"networks[0].timing.nothing": [1.0]}))
    assert not list(tmp_path.iterdir())
