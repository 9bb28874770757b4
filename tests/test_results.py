"""The result object: counts, event log, frames, figures, save and load."""
import json

import numpy as np
import pytest

import nqcs
from nqcs.examples import robot_arms as ra
from helpers import ErrorThreshold, linear_loop


@pytest.fixture(scope="module")
def res():
    sysm = linear_loop(trigger=ErrorThreshold(0.01), T=0.05, Delta=0.02, eps=0.01, timing="uniform",
                       quantizer=nqcs.UniformQuantizer(0.3, 5.0), zoom=nqcs.Zoom(omega=0.95), n_networks=2)
    return nqcs.simulate(sysm, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=3)


def test_save_load_roundtrip_is_equal(res, tmp_path):
    path = res.save(tmp_path / "run")
    assert path.suffix == ".npz"
    back = nqcs.load(path)
    assert back == res
    assert back.summary() == res.summary()
    back.event_node[0] += 1
    assert back != res


def test_load_refuses_other_format_versions(res, tmp_path):
    path = res.save(tmp_path / "run.npz")
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["__meta__"]))
    meta["format_version"] = 99
    arrays["__meta__"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="result format version 99 is not supported"):
        nqcs.load(tmp_path / "bad.npz")


def test_counts_are_consistent_with_the_event_log(res):
    for i, name in enumerate(res.network_names):
        assert res.node_transmissions(name).sum() == res.transmissions[i]
        assert res.node_samples(i).sum() == res.samples[i]
        assert res.transmission_times(name).size == res.transmissions[i]
    s = res.summary()
    json.dumps(s)
    assert [n["samples"] for n in s["networks"]] == res.samples.tolist()
    with pytest.raises(ValueError, match="unknown network 'radio'"):
        res.node_transmissions("radio")


def test_frames_and_plot(res):
    df = res.to_frame()
    assert len(df) == res.t.size and "eta.x0" in df and "mu.sensors.y1" in df and "kappa.actuators" in df
    ev = res.events_frame()
    assert set(ev["kind"]) == {"sampling", "arrival"} and set(ev["network"]) == {"sensors", "actuators"}
    fig = res.plot(title="x")
    assert len(fig.axes) == 3                    # tracking, cumulative transmissions, raster
    assert np.isclose(res.eta, res.x_p - res.x_r).all()


def test_pickle_roundtrip_of_the_description():
    import pickle

    sysm = ra.build("tod", "event", T=0.014, Delta=0.0025)
    back = pickle.loads(pickle.dumps(sysm))
    r1 = nqcs.simulate(sysm, 0.3, xp0=ra.XP0, xr0=ra.XR0, seed=1)
    r2 = nqcs.simulate(back, 0.3, xp0=ra.XP0, xr0=ra.XR0, seed=1)
    assert r1 == r2


def test_a_reference_with_another_state_dimension_tracks_by_outputs(tmp_path):
    """Legal (only inputs and outputs must match): the tracking error is y_p - y_r, everywhere the same."""
    plant = nqcs.System.linear([[0.0, 1.0], [-2.0, -1.0]], [[0.0], [1.0]], [[1.0, 0.0]], name="p")
    ref = nqcs.System.linear([[-1.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, -3.0]], [[1.0], [0.0], [0.0]],
                             [[1.0, 1.0, 0.0]], name="r3")
    net = nqcs.Network("bus", [nqcs.Node("y", ["yp", "yr"]), nqcs.Node("u", ["uc"])], T=0.05, Delta=0.01)
    sysm = nqcs.NetworkedSystem(plant=plant, reference=ref, controller=nqcs.System.static_gain([[-2.0, 2.0]]),
                                networks=[net])
    for engine in ("reference", "fast"):
        res = nqcs.simulate(sysm, 1.0, xp0=[1.0, 0.0], xr0=[0.2, 0.1, 0.0], engine=engine)
        assert res.eta.shape == (res.t.size, 1) and res.eta_labels == ["y0"]
        assert np.allclose(res.eta[:, 0], res.z[:, 0] - res.z[:, 1])
        assert res.meta["max_tracking_error"] == pytest.approx(np.abs(res.eta[:, 0]).max())
        assert "eta.y0" in res.to_frame()
        res.plot()
        assert res.summary()["networks"][0]["max_tracking_error"] == pytest.approx(np.abs(res.eta[:, 0]).max())
    df = nqcs.simulate_batch(sysm, 0.5, xp0=[[1.0, 0.0], [0.5, 0.0]], xr0=[0.2, 0.1, 0.0], workers=1)
    assert np.all(np.isfinite(df["final_tracking_error"]))
    full = nqcs.simulate(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.2, 0.1, 0.0])
    assert df["max_tracking_error"][0] == pytest.approx(np.abs(full.eta[:, 0]).max(), rel=1e-12)
    for engine in ("reference", "fast"):      # the largest error is taken over every point, stored or not
        ev = nqcs.simulate(sysm, 0.5, xp0=[1.0, 0.0], xr0=[0.2, 0.1, 0.0], engine=engine, store="events")
        assert ev.meta["max_tracking_error"] == pytest.approx(full.meta["max_tracking_error"], rel=1e-12)


def _good(tmp_path):
    res = nqcs.simulate(linear_loop(), 0.3, xp0=[1.0, 0.0], xr0=[0.0, 0.0])
    return res, res.save(tmp_path / "good.npz")


def test_damaged_or_foreign_files_are_named_errors(tmp_path):
    from nqcs.results import ResultFileError

    res, good = _good(tmp_path)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip at all" * 10)
    with pytest.raises(ResultFileError, match="junk.npz: not a readable nqcs result"):
        nqcs.load(junk)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ResultFileError, match="cut.npz"):
        nqcs.load(cut)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ResultFileError, match=r"other.npz: not an nqcs result: missing '__meta__'"):
        nqcs.load(other)

    def tampered(name, **change):
        with np.load(good) as f:
            arrays = {k: f[k] for k in f.files}
        meta = json.loads(str(arrays.pop("__meta__")))
        meta.update(change.pop("meta", {}))
        arrays.update(change)
        path = tmp_path / name
        np.savez(path, __meta__=np.array(json.dumps(meta)), **arrays)
        return path

    with pytest.raises(ResultFileError, match=r"meta.status_code = 7 is not a status"):
        nqcs.load(tampered("s.npz", meta={"status_code": 7}))
    with pytest.raises(ResultFileError, match=r"meta.network_names is missing or not a list"):
        nqcs.load(tampered("n.npz", meta={"network_names": "net"}))
    with pytest.raises(ResultFileError, match=r"x_p has shape \(3, 2\), expected"):
        nqcs.load(tampered("x.npz", x_p=np.zeros((3, 2))))
    with pytest.raises(ResultFileError, match=r"event_node holds a node index outside"):
        nqcs.load(tampered("e.npz", event_node=res.event_node + 10))
    assert nqcs.load(good) == res


def test_a_failed_save_leaves_the_old_file_whole(tmp_path, monkeypatch):
    res, good = _good(tmp_path)
    before = good.read_bytes()

    def boom(f, **arrays):
        f.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError, match="No space left"):
        res.save(good)
    monkeypatch.undo()
    assert good.read_bytes() == before and nqcs.load(good) == res
    assert [p.name for p in tmp_path.iterdir()] == ["good.npz"]          # no temporary file left behind


def _tamper(good, path, meta=None, **arrays_change):
    with np.load(good) as f:
        arrays = {k: f[k] for k in f.files}
    m = json.loads(str(arrays.pop("__meta__")))
    m.update(meta or {})
    arrays.update(arrays_change)
    np.savez(path, __meta__=np.array(json.dumps(m)), **arrays)
    return path


@pytest.mark.parametrize("change, says", [
    (dict(event_transmitted="float"), r"event_transmitted has dtype float64, expected bool"),
    (dict(event_network="float"), r"event_network has dtype float64, expected integers"),
    (dict(j="float"), r"j has dtype float64, expected integers"),
    (dict(event_kind=5), r"event_kind holds \[5\], expected only \[0, 1\]"),
    (dict(meta={"network_signals": [[1, 2], [3]]}), r"meta.network_signals must be a list of lists of names"),
    (dict(meta={"status_code": True}), r"meta.status_code = True is not a status"),
    (dict(meta={"status_code": 0.0}), r"meta.status_code = 0.0 is not a status"),
    (dict(meta={"message": 5}), r"meta.message = 5 must be a string"),
    (dict(meta={"max_tracking_error": "big"}), r"meta.max_tracking_error = 'big' must be a number or null"),
    (dict(meta={"mu_underflow": ["x", None]}), r"meta.mu_underflow must hold a time"),
    (dict(meta={"engine_info": {"compile_s": "slow"}}), r"meta.engine_info must be an object"),
    (dict(event_t="objects"), r"event_t holds Python objects \(pickled data\)"),
])
def test_load_checks_dtypes_and_values_and_names_the_field(res, tmp_path, change, says):
    from nqcs.results import ResultFileError

    good = res.save(tmp_path / "good.npz")
    with np.load(good) as f:
        cur = {k: f[k] for k in f.files}
    arrays = {}
    for k, v in change.items():
        if k == "meta":
            continue
        if v == "float":
            arrays[k] = cur[k].astype(float)
        elif v == "objects":
            arrays[k] = np.array([{"a": 1}] * cur[k].size, dtype=object)
        else:
            a = cur[k].copy()
            a[0] = v
            arrays[k] = a
    path = _tamper(good, tmp_path / "bad.npz", change.get("meta"), **arrays)
    with pytest.raises(ResultFileError, match=r"bad.npz: " + says) as ei:
        nqcs.load(path)
    assert "allow_pickle" not in str(ei.value)


def test_load_names_files_that_are_not_npz_archives(tmp_path):
    from nqcs.results import ResultFileError

    np.save(tmp_path / "plain.npy", np.arange(3))
    with pytest.raises(ResultFileError, match=r"plain.npy: a single numpy array \(.npy\), not an nqcs result"):
        nqcs.load(tmp_path / "plain.npy")
    for name, data in (("random.npz", bytes(range(7, 250)) * 4), ("text.npz", b"hello world\n"), ("empty.npz", b"")):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ResultFileError, match=name + ": not a readable nqcs result") as ei:
            nqcs.load(tmp_path / name)
        assert "allow_pickle" not in str(ei.value) and "pickled" not in str(ei.value)


def test_a_run_of_each_engine_agrees_but_is_not_equal():
    import dataclasses

    sysm = linear_loop(trigger=nqcs.PaperETM(gamma=10.0, rho=0.1, lambda_bar=0.5))
    kw = dict(xp0=[1.0, -0.5], xr0=[0.0, 0.0], seed=3)
    fast = nqcs.simulate(sysm, 1.0, engine="fast", **kw)
    ref = nqcs.simulate(sysm, 1.0, engine="reference", **kw)
    assert fast.meta["engine"] == "fast"
    assert fast != ref                                   # meta says which engine ran
    assert fast.agrees_with(ref) and fast.agrees_with(ref, atol=1e-9)
    x = fast.x_p.copy()
    x[-1, 0] += 1e-6
    off = dataclasses.replace(fast, x_p=x)
    assert not off.agrees_with(ref, atol=1e-9) and off.agrees_with(ref, atol=1e-5)
    tx = fast.event_transmitted.copy()
    tx[np.flatnonzero(fast.event_kind == 0)[1]] ^= True     # one decision flipped: never within a tolerance
    assert not dataclasses.replace(fast, event_transmitted=tx).agrees_with(ref, atol=1.0)
    with pytest.raises(TypeError, match="two SimulationResults"):
        fast.agrees_with(fast.x_p)
