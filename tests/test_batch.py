"""simulate_batch at the user's surface: every run a row, options validated like simulate, seeds spawned."""
import os

import numpy as np
import pytest

import nqcs

STABLE = [[0.0, 1.0], [-2.0, -1.0]]


def build(gain=1.0, T=0.05, taps=None):
    plant = nqcs.System.linear(STABLE, [[0.0], [1.0]], np.eye(2))
    if gain < 0:
        raise ValueError(f"gain={gain} must be non-negative")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=T, Delta=0.01,
                       eps=T / 2, timing="uniform")
    return nqcs.NetworkedSystem(plant=plant, controller=nqcs.System.static_gain([[-gain, -gain, gain, gain]]),
                                networks=[net])


def test_a_failing_run_is_a_row_not_the_end_of_the_batch():
    df = nqcs.simulate_batch(build, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], workers=1,
                             params=[dict(gain=1.0), dict(gain=-1.0), dict(gain=2.0)])
    assert list(df["status"]) == ["success", "error", "success"]
    assert "gain=-1.0 must be non-negative" in df.loc[1, "message"]
    df = nqcs.simulate_batch(build(), 0.5, xp0=[[1.0, 0.0], [np.nan, 0.0]], xr0=[0.0, 0.0], workers=1)
    assert list(df["status"]) == ["success", "error"] and "xp0[0]=nan must be finite" in df.loc[1, "message"]


@pytest.mark.parametrize("kw, match", [
    (dict(t_final=0.0), "t_final=0.0 must be positive"),
    (dict(t_final=-1.0), "t_final=-1.0 must be positive"),
    (dict(t_final=float("nan")), "t_final=nan must be positive"),
    (dict(max_step=0.0), "max_step=0.0 must be positive"),
    (dict(max_step=-1.0), "max_step=-1.0 must be positive"),
    (dict(max_norm=float("nan")), "max_norm=nan must be positive"),
    (dict(engine="bogus"), "unknown engine 'bogus'"),
    (dict(seeds=[0.7, 1.9]), r"seeds\[0\]=0.7 must be a whole number"),
    (dict(seeds=[-1, 2]), r"seeds\[0\]=-1 must be >= 0"),
])
def test_options_are_validated_as_in_simulate(kw, match):
    args = dict(t_final=0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], n_runs=2, workers=1)
    if "seeds" in kw:
        args.pop("n_runs")
    args.update(kw)
    with pytest.raises((ValueError, TypeError), match=match):
        nqcs.simulate_batch(build(), args.pop("t_final"), **args)


def test_parameters_with_lists_and_reserved_names():
    df = nqcs.simulate_batch(build, 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0], workers=1,
                             params=[dict(gain=1.0, taps=[1, 2]), dict(gain=1.0, taps=[3])])
    assert list(df["status"]) == ["success", "success"] and df.loc[1, "taps"] == [3]
    for name in ("run", "status", "seed", "samples[bus]"):
        with pytest.raises(ValueError, match=r"uses the column name\(s\)"):
            nqcs.simulate_batch(build, 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0], params=[{name: 1}])


def test_seeds_are_spawned_from_one_root_and_rows_carry_version_and_model_hash():
    sysm = build()
    df = nqcs.simulate_batch(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], n_runs=3, workers=1, seed_root=7)
    assert list(df["spawn_key"]) == [0, 1, 2] and df["seed"].isna().all()
    for k in range(3):
        r = nqcs.simulate(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0],
                          seed=np.random.SeedSequence(7, spawn_key=(k,)))
        assert df.loc[k, "samples[bus]"] == r.samples[0] and df.loc[k, "transmissions[bus]"] == r.transmissions[0]
    assert len(set(df["samples[bus]"])) > 1 or len(set(df["final_tracking_error"])) > 1   # different draws
    assert set(df["nqcs_version"]) == {nqcs.__version__}
    assert len(set(df["model_hash"])) == 1 and len(df.loc[0, "model_hash"]) == 16
    other = nqcs.simulate_batch(build(gain=2.0), 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], n_runs=1, workers=1)
    assert other.loc[0, "model_hash"] != df.loc[0, "model_hash"]


def gain_from(Kv):
    return build(gain=float(Kv[1000]))


def test_long_array_parameters_never_share_a_model():
    a = np.linspace(1.0, 2.0, 2000)
    b = a.copy()
    b[1000] = 5.0                                              # repr(a) == repr(b): numpy abbreviates both
    df = nqcs.simulate_batch(gain_from, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], params=[{"Kv": a}, {"Kv": b}],
                             seeds=[0, 0], workers=1)
    assert df.loc[0, "model_hash"] != df.loc[1, "model_hash"]
    assert df.loc[0, "final_tracking_error"] != df.loc[1, "final_tracking_error"]
    for bad in (dict(chunksize=-1), dict(workers=-1), dict(chunksize=0)):
        with pytest.raises(ValueError, match="must be a whole number >= 1"):
            nqcs.simulate_batch(build(), 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], n_runs=2, **bad)


def dies_for(T=0.05, die=False):
    if die:
        os._exit(3)                      # a user function that ends its process
    return build(T=T)


def test_a_worker_that_dies_loses_only_its_own_run():
    df = nqcs.simulate_batch(dies_for, 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0], workers=2, chunksize=2,
                             params=[dict(T=0.05), dict(die=True), dict(T=0.04), dict(T=0.03), dict(T=0.02)])
    assert list(df["run"]) == [0, 1, 2, 3, 4]
    assert list(df["status"]) == ["success", "error", "success", "success", "success"], df[["status", "message"]]
    assert "the process running it died" in df.loc[1, "message"] and df.loc[1, "die"]


def test_a_builder_that_cannot_go_to_workers_runs_here_with_a_warning():
    with pytest.warns(RuntimeWarning, match="cannot be sent to worker processes"):
        df = nqcs.simulate_batch(lambda **p: build(**p), 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0], workers=2,
                                 chunksize=1, params=[dict(T=0.05), dict(T=0.04), dict(T=0.03)])
    assert list(df["status"]) == ["success"] * 3


def test_a_repeated_seed_follows_the_scenario_files_rule():
    from nqcs.scenario import ScenarioError, parse_scenario
    from test_scenario import BASE

    with pytest.raises(ValueError, match=r"seeds: seed\(s\) \[1\] given more than once to runs that differ in nothing"):
        nqcs.simulate_batch(build(), 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seeds=[1, 1], workers=1)
    with pytest.raises(ScenarioError, match=r"simulation.seeds: seed\(s\) \[1\] given more than once to runs that"):
        parse_scenario(BASE.replace("horizon = 1.0", "horizon = 1.0\nseeds = [1, 1]"))
    # over different parameters or initial states a seed may repeat (common random numbers)
    df = nqcs.simulate_batch(build(), 0.3, xp0=[[1.0, 0.0], [0.5, 0.0]], xr0=[0.0, 0.0], seeds=[1, 1], workers=1)
    assert list(df["status"]) == ["success", "success"]


def test_the_method_and_its_tolerances_reach_every_run():
    sysm = build()
    kw = dict(xp0=[1.0, 0.0], xr0=[0.0, 0.0], method="rk45", rtol=1e-7, atol=1e-9)
    df = nqcs.simulate_batch(sysm, 0.5, seeds=[3, 4], workers=1, **kw)
    for seed, row in zip([3, 4], df.itertuples()):
        res = nqcs.simulate(sysm, 0.5, seed=seed, **kw)
        assert row.final_tracking_error == res.tracking_error_norm()[-1]
    with pytest.raises(ValueError, match="unknown method 'euler'"):
        nqcs.simulate_batch(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.0, 0.0], method="euler", workers=1)
