"""The one result object of a simulation.

Array convention (written once, here)
-------------------------------------
Stored points are indexed by ``k`` in hybrid time order; every trajectory is
time-major, shape ``(n_points, n_components)``:

* ``t`` ``(n,)`` and ``j`` ``(n,)``: hybrid time. A point is stored at the start,
  at the end of every flow (``j`` unchanged, ``t`` grown) and after every jump
  (``t`` unchanged, ``j`` grown by one).
* ``x_p``, ``x_r``, ``x_c``: states; ``eta = x_p - x_r``: the tracking error.
* ``z``: the full signal vector ``(y_p, y_r, u_f, u_c)``; ``zhat``: the values
  the receivers use (held values of networked entries, live values of direct
  ones); ``e = zhat - z``: the network-induced error (zero for direct entries).
* ``mu`` ``(n, n_nodes)``: zoom parameters, nodes of all networks in order;
  ``m`` ``(n, n_z)``: the stored update; ``tau``, ``kappa``, ``b`` ``(n, N)``.

The event log holds one row per jump: ``event_t``, ``event_j`` (``j`` after
the jump), ``event_network``, ``event_kind`` (0 sampling, 1 arrival),
``event_node`` (0-based node chosen by the protocol), ``event_transmitted``
(the trigger's decision for that sample), ``event_gamma`` (``Gamma_i`` at
sampling instants, NaN at arrivals), ``event_saturated`` (``|z| > m mu`` for
the quantized node).

``meta["warnings"]`` (read as ``result.warnings``) holds the run diagnostics of
:mod:`nqcs.diagnostics`: an inert event-triggered mechanism, a network that never
transmitted, quantizer saturations, a tracking error that did not decay.

Saved files are ``.npz`` archives: every array above under its own name, plus
``__meta__``, a JSON document with the labels, status and options. ``load``
gives back a result equal (``==``) to the saved one.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .errors import STATUS_NAMES, STATUS_SUCCESS, check_nonnegative

__all__ = ["SimulationResult", "load", "ResultFileError"]

FORMAT_VERSION = 1
_ARRAYS = ("t", "j", "x_p", "x_r", "x_c", "z", "zhat", "e", "mu", "tau", "kappa", "b", "m",
           "event_t", "event_j", "event_network", "event_kind", "event_node", "event_transmitted",
           "event_gamma", "event_saturated")


def count_by_network(network: np.ndarray, sel: np.ndarray, n: int) -> np.ndarray:
    """How many of the events selected by the boolean mask ``sel`` each of the ``n`` networks has.

    For a few networks, one ``count_nonzero`` each: a boolean index into the log and a ``bincount``
    took about 3x as long (25 µs of the paper's 9,200 events, a twentieth of the Python around a run)."""
    if n <= 8:
        return np.array([np.count_nonzero(sel & (network == i)) for i in range(n)], dtype=int)
    return np.bincount(network[sel], minlength=n).astype(int)


def log_counts(network, kind, transmitted, saturated, n: int) -> np.ndarray:
    """Per network, from the event log: sampling instants, transmissions and quantizer saturations at
    sampling instants, shape ``(n, 3)`` (what the compiled kernel counts as it logs, ``nqcs.kernels.fast``)."""
    k0 = np.asarray(kind) == 0
    return np.stack([count_by_network(network, k0, n), count_by_network(network, k0 & transmitted, n),
                     count_by_network(network, k0 & saturated, n)], axis=1).reshape(n, 3)


@dataclass(eq=False)
class SimulationResult:
    """Trajectories, event log and counts of one run; see the module docstring for shapes."""

    t: np.ndarray
    j: np.ndarray
    x_p: np.ndarray
    x_r: np.ndarray
    x_c: np.ndarray
    z: np.ndarray
    zhat: np.ndarray
    e: np.ndarray
    mu: np.ndarray
    tau: np.ndarray
    kappa: np.ndarray
    b: np.ndarray
    m: np.ndarray
    event_t: np.ndarray
    event_j: np.ndarray
    event_network: np.ndarray
    event_kind: np.ndarray
    event_node: np.ndarray
    event_transmitted: np.ndarray
    event_gamma: np.ndarray
    event_saturated: np.ndarray
    meta: dict = field(default_factory=dict)

    # -- status -------------------------------------------------------------------------
    @property
    def status(self) -> str:
        """``"success"`` or ``"diverged"``."""
        return STATUS_NAMES[self.meta.get("status_code", STATUS_SUCCESS)]

    @property
    def success(self) -> bool:
        return self.meta.get("status_code", STATUS_SUCCESS) == STATUS_SUCCESS

    @property
    def message(self) -> str:
        return self.meta.get("message", "")

    @property
    def warnings(self) -> list[dict]:
        """Run diagnostics, ``{"code", "network", "message"}`` each (:func:`nqcs.diagnostics.diagnose`).

        An inert event-triggered mechanism, a network that never transmitted,
        quantizer saturations, a tracking error that did not decay: what a plain
        ``success`` does not say. Empty when nothing was found.
        """
        return [dict(w) for w in self.meta.get("warnings", [])]

    # -- labels -------------------------------------------------------------------------
    @property
    def network_names(self) -> list[str]:
        return list(self.meta["network_names"])

    @property
    def node_names(self) -> list[list[str]]:
        return [list(n) for n in self.meta["node_names"]]

    @property
    def eta(self) -> np.ndarray:
        """The tracking error: ``x_p - x_r`` (shape ``(n, n_p)``), or ``y_p - y_r`` (``(n, n_y)``) where the
        reference's state dimension differs from the plant's (the paper has ``n_r = n_p``); see :attr:`eta_labels`.
        """
        if self.x_p.shape[1] == self.x_r.shape[1]:
            return self.x_p - self.x_r
        ny = len(self._output_labels())
        return self.z[:, :ny] - self.z[:, ny:2 * ny]

    @property
    def eta_labels(self) -> list[str]:
        """Names of the components of :attr:`eta`: the plant's states, or its outputs where the dimensions differ."""
        if self.x_p.shape[1] == self.x_r.shape[1]:
            return list(self.meta["state_labels"]["x_p"])
        return self._output_labels()

    def _output_labels(self) -> list[str]:
        return [s[3:] for s in self.meta["signal_labels"] if s.startswith("yp.")]

    def _net(self, network) -> int:
        names = self.network_names
        if isinstance(network, str):
            if network not in names:
                raise ValueError(f"unknown network {network!r}; networks: {names}")
            return names.index(network)
        if not 0 <= int(network) < len(names):
            raise ValueError(f"network index {network!r} out of range 0..{len(names) - 1}")
        return int(network)

    # -- counts, derived from the event log ----------------------------------------------
    def _mask(self, i, kind):
        return (self.event_network == i) & (self.event_kind == kind)

    @property
    def samples(self) -> np.ndarray:
        """Sampling instants per network, shape ``(N,)``."""
        return count_by_network(self.event_network, self.event_kind == 0, len(self.meta["network_names"]))

    @property
    def transmissions(self) -> np.ndarray:
        """Successful transmissions (``Gamma >= 0``) per network, shape ``(N,)``."""
        return count_by_network(self.event_network, (self.event_kind == 0) & self.event_transmitted,
                                len(self.meta["network_names"]))

    def node_transmissions(self, network) -> np.ndarray:
        """Transmissions of each node of ``network`` (name or index)."""
        i = self._net(network)
        sel = self._mask(i, 0) & self.event_transmitted
        return np.bincount(self.event_node[sel], minlength=len(self.node_names[i]))

    def node_samples(self, network) -> np.ndarray:
        """Sampling instants at which each node of ``network`` was chosen by the protocol."""
        i = self._net(network)
        return np.bincount(self.event_node[self._mask(i, 0)], minlength=len(self.node_names[i]))

    def saturations(self, network) -> np.ndarray:
        """Quantizer saturations (``|z| > m mu``) of each node of ``network`` at sampling instants."""
        i = self._net(network)
        sel = self._mask(i, 0) & self.event_saturated
        return np.bincount(self.event_node[sel], minlength=len(self.node_names[i]))

    def transmission_times(self, network, node=None) -> np.ndarray:
        """Sampling instants of ``network`` whose sample was transmitted (optionally of one node)."""
        i = self._net(network)
        sel = self._mask(i, 0) & self.event_transmitted
        if node is not None:
            nodes = self.node_names[i]
            k = nodes.index(node) if isinstance(node, str) else int(node)
            sel &= self.event_node == k
        return self.event_t[sel]

    def events(self, network=None) -> dict:
        """The event log (all networks, or one) as a dict of equal-length arrays."""
        sel = np.ones(self.event_t.shape, bool) if network is None else self.event_network == self._net(network)
        return {k[len("event_"):]: getattr(self, k)[sel] for k in _ARRAYS if k.startswith("event_")}

    def summary(self) -> dict:
        """Status, run diagnostics (:attr:`warnings`) and counts per network, plain Python types (JSON-ready)."""
        out = {"status": self.status, "message": self.message, "t_final": float(self.t[-1]),
               "warnings": self.warnings, "networks": []}
        for i, name in enumerate(self.network_names):
            out["networks"].append({
                "name": name, "samples": int(self.samples[i]), "transmissions": int(self.transmissions[i]),
                "node_transmissions": dict(zip(self.node_names[i], map(int, self.node_transmissions(i)))),
                "saturations": int(self.saturations(i).sum()),
                "mu_underflow_t": self.meta["mu_underflow"][i],
                **self._network_errors(i),
            })
        return out

    def _network_errors(self, i) -> dict:
        """Final and largest stored ``|y_p - y_r|`` of network ``i``'s output pairs (``None`` if it carries none)."""
        if not self._output_pairs(i) or self.t.size == 0:
            return {"final_tracking_error": None, "max_tracking_error": None}
        e = self.network_tracking_error(i)
        return {"final_tracking_error": float(e[-1]), "max_tracking_error": float(e.max())}

    def tracking_error_norm(self) -> np.ndarray:
        """``|eta(t, j)|`` at every stored point."""
        return np.linalg.norm(self.eta, axis=1)

    def network_tracking_error(self, network) -> np.ndarray:
        """``|y_p - y_r|`` over the outputs that ``network`` (name or index) carries at both ends, per stored point.

        For the paper's example, network ``arm i`` carries arm ``i``'s angle and
        velocity, and this is ``|eta_i|``. A network that carries no output pair gives zeros.
        """
        ks = self._output_pairs(self._net(network))
        ny = len(self._output_labels())
        return np.linalg.norm(self.z[:, ks] - self.z[:, [ny + k for k in ks]], axis=1)

    def _output_pairs(self, i) -> list[int]:
        """The output indices ``k`` whose ``yp[k]`` and ``yr[k]`` both travel on network ``i``."""
        sig = self.meta["network_signals"][i]
        return [int(s[3:-1]) for s in sig if s.startswith("yp[") and f"yr[{s[3:-1]}]" in sig]

    # -- conversions ----------------------------------------------------------------------
    def to_frame(self):
        """The trajectories as a pandas DataFrame, one row per stored point, labelled columns."""
        import pandas as pd

        cols = {"t": self.t, "j": self.j}
        groups = (("x_p", self.meta["state_labels"]["x_p"]), ("x_r", self.meta["state_labels"]["x_r"]),
                  ("x_c", self.meta["state_labels"]["x_c"]))
        for key, labels in groups:
            for k, lab in enumerate(labels):
                cols[f"{key}.{lab}"] = getattr(self, key)[:, k]
        eta = self.eta
        for k, lab in enumerate(self.eta_labels):
            cols[f"eta.{lab}"] = eta[:, k]
        for key in ("z", "zhat", "e"):
            for k, lab in enumerate(self.meta["signal_labels"]):
                cols[f"{key}.{lab}"] = getattr(self, key)[:, k]
        for k, lab in enumerate(self.meta["mu_labels"]):
            cols[f"mu.{lab}"] = self.mu[:, k]
        for i, name in enumerate(self.network_names):
            for key in ("tau", "kappa", "b"):
                cols[f"{key}.{name}"] = getattr(self, key)[:, i]
        return pd.DataFrame(cols)

    def to_timeresponse(self):
        """The plant's response as python-control ``TimeResponseData`` (needs the ``control`` package).

        Outputs ``y_p``, states ``x_p`` and inputs ``u^ = u_c^ + u_f^`` (what the plant received),
        at every stored point (a jump appears as two points at the same time).
        """
        try:
            import control
        except ImportError as err:  # pragma: no cover - optional dependency
            raise ImportError("to_timeresponse needs python-control: pip install 'nqcs[control]'") from err
        labels = self.meta["signal_labels"]
        ny = sum(1 for s in labels if s.startswith("yp."))
        nu = (len(labels) - 2 * ny) // 2
        u = self.zhat[:, 2 * ny + nu:] + self.zhat[:, 2 * ny:2 * ny + nu]
        return control.TimeResponseData(
            self.t, self.z[:, :ny].T, self.x_p.T, u.T,
            output_labels=[s[3:] for s in labels[:ny]], state_labels=self.meta["state_labels"]["x_p"],
            input_labels=[s[3:] for s in labels[2 * ny + nu:]], title="nqcs: plant response")

    def events_frame(self):
        """The event log as a pandas DataFrame with network and node names."""
        import pandas as pd

        ev = self.events()
        names = self.network_names
        df = pd.DataFrame(ev)
        df["network"] = [names[i] for i in ev["network"]]
        df["node"] = [self.node_names[i][k] for i, k in zip(ev["network"], ev["node"])]
        df["kind"] = np.where(ev["kind"] == 0, "sampling", "arrival")
        return df

    # -- persistence ----------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write a ``.npz`` archive (see the module docstring); returns the path."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        from .fileio import atomic_write

        arrays = {k: getattr(self, k) for k in _ARRAYS}
        meta = dict(self.meta, format_version=FORMAT_VERSION)
        with atomic_write(path) as f:          # a failed write leaves the old file, never half a new one
            np.savez_compressed(f, __meta__=np.array(json.dumps(meta)), **arrays)
        return path

    def __eq__(self, other):
        if not isinstance(other, SimulationResult):
            return NotImplemented
        for k in _ARRAYS:
            a, b = getattr(self, k), getattr(other, k)
            if a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                return False
        # how the run was computed (compile time) is not what it computed: left out of the comparison
        strip = lambda d: {k: v for k, v in d.items() if k not in ("format_version", "engine_info")}  # noqa: E731
        return json.loads(json.dumps(strip(self.meta))) == json.loads(json.dumps(strip(other.meta)))

    def agrees_with(self, other: "SimulationResult", *, atol: float = 0.0) -> bool:
        """Whether two runs of one model agree: the same event log (times, kinds, nodes, decisions, to the bit)
        and every stored array within ``atol``; ``meta`` (the engine, the seeds, the compile time) is left
        out. ``==`` compares ``meta`` as well: a run of each engine is never ``==``, even bit for bit.

        >>> import nqcs
        >>> fast = nqcs.simulate(system, 5.0, engine="fast")            # doctest: +SKIP
        >>> fast.agrees_with(nqcs.simulate(system, 5.0, engine="reference"), atol=1e-9)   # doctest: +SKIP
        True
        """
        if not isinstance(other, SimulationResult):
            raise TypeError(f"agrees_with compares two SimulationResults, got {type(other).__name__}")
        atol = check_nonnegative("agrees_with", "atol", atol)
        for k in _ARRAYS:
            a, b = getattr(self, k), getattr(other, k)
            if a.shape != b.shape:
                return False
            exact = (k.startswith("event_") and k != "event_gamma") or a.dtype.kind != "f" or b.dtype.kind != "f"
            if exact or atol == 0.0:
                if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f" and b.dtype.kind == "f"):
                    return False
            elif not np.allclose(a, b, rtol=0.0, atol=atol, equal_nan=True):
                return False
        return True

    # -- figures --------------------------------------------------------------------------
    def plot(self, *, ax=None, title: str | None = None, outputs=None):
        """Tracking error per component, cumulative transmissions and a transmission raster per node.

        ``ax``: one matplotlib Axes (the tracking error is drawn there) or three (all panels);
        ``None`` makes a new figure. Returns the ``Figure``.
        """
        from .plotting import plot_result

        return plot_result(self, ax=ax, title=title, outputs=outputs)


class ResultFileError(ValueError):
    """A file that is not a readable nqcs result; the message names the file and what is wrong."""


#: The dtype kinds each array may have (numpy's ``dtype.kind``: f float, i/u integer, b bool).
_DTYPES = tuple((k, "f", "floating point") for k in ("t", "x_p", "x_r", "x_c", "z", "zhat", "e", "m", "mu", "tau",
                                                     "event_t", "event_gamma")) + (
    *((k, "iu", "integers") for k in ("j", "kappa", "event_j", "event_network", "event_kind", "event_node")),
    ("b", "iub", "integers (the flag b_i: 0 or 1)"),
    ("event_transmitted", "b", "bool (the trigger's decision)"), ("event_saturated", "b", "bool"))


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


_META_LISTS = ("network_names", "node_names", "network_signals", "signal_labels", "mu_labels", "mu_underflow",
               "networked")


def load(path) -> SimulationResult:
    """Read a result written by :meth:`SimulationResult.save`; a foreign or damaged file raises
    :class:`ResultFileError` naming the file and the field."""
    import zipfile

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(6)
    except IsADirectoryError:
        raise ResultFileError(f"{path}: is a folder, not an nqcs result (.npz written by SimulationResult.save)"
                              ) from None
    except FileNotFoundError:
        raise
    except OSError as err:
        raise ResultFileError(f"{path}: cannot read it ({err.strerror or err})") from None
    if head == b"\x93NUMPY":
        raise ResultFileError(f"{path}: a single numpy array (.npy), not an nqcs result (an .npz archive written by "
                              "SimulationResult.save)")
    if not head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        raise ResultFileError(f"{path}: not a readable nqcs result (.npz written by SimulationResult.save): "
                              + (f"not a zip archive, it starts with {head!r}" if head else "the file is empty"))
    try:
        with np.load(path, allow_pickle=False) as f:
            if not hasattr(f, "files"):
                raise ResultFileError(f"{path}: not an nqcs result (.npz archive written by SimulationResult.save)")
            missing = [k for k in ("__meta__",) + _ARRAYS if k not in f.files]
            if missing:
                raise ResultFileError(f"{path}: not an nqcs result: missing {', '.join(repr(k) for k in missing[:5])}"
                                      + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
            key = "__meta__"
            meta_text = str(f["__meta__"])
            arrays = {}
            for key in _ARRAYS:
                arrays[key] = f[key]
    except ResultFileError:
        raise
    except ValueError as err:
        if "pickle" not in str(err):
            raise ResultFileError(f"{path}: not a readable nqcs result (.npz written by SimulationResult.save): "
                                  f"ValueError: {err}") from None
        raise ResultFileError(f"{path}: {key} holds Python objects (pickled data), which nqcs never writes; "
                              "not an nqcs result, and not loaded (a pickle can run code)") from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as err:
        raise ResultFileError(f"{path}: not a readable nqcs result (.npz written by SimulationResult.save): "
                              f"{type(err).__name__}: {err}") from None
    try:
        meta = json.loads(meta_text)
    except json.JSONDecodeError as err:
        raise ResultFileError(f"{path}: its __meta__ is not valid JSON: {err}") from None
    if not isinstance(meta, dict):
        raise ResultFileError(f"{path}: __meta__ must be a JSON object, got {type(meta).__name__}")
    version = meta.pop("format_version", None)
    if version != FORMAT_VERSION:
        raise ResultFileError(f"{path}: result format version {version!r} is not supported (expected {FORMAT_VERSION})")
    _check_loaded(path, arrays, meta)
    return SimulationResult(**arrays, meta=meta)


def _check_loaded(path, A, meta):
    """Every field a result's methods rely on, with the right type and length (errors name the field)."""
    def bad(field, why):
        raise ResultFileError(f"{path}: {field} {why}")

    code = meta.get("status_code", STATUS_SUCCESS)
    if not _is_int(code) or code not in STATUS_NAMES:
        bad("meta.status_code", f"= {code!r} is not a status ({sorted(STATUS_NAMES)})")
    if not isinstance(meta.get("message", ""), str):
        bad("meta.message", f"= {meta['message']!r} must be a string")
    for k in ("max_tracking_error", "t_final", "max_step", "max_norm"):
        if k in meta and not (meta[k] is None or _is_num(meta[k])):
            bad(f"meta.{k}", f"= {meta[k]!r} must be a number or null")
    for k in ("engine", "method", "nqcs_version"):
        if k in meta and not isinstance(meta[k], str):
            bad(f"meta.{k}", f"= {meta[k]!r} must be a string")
    if "store" in meta and not (isinstance(meta["store"], str) or _is_int(meta["store"])):
        bad("meta.store", f"= {meta['store']!r} must be 'full', 'events' or a whole number")
    info = meta.get("engine_info")
    if info is not None and not (isinstance(info, dict) and _is_num(info.get("compile_s", 0))
                                 and isinstance(info.get("fallback_reason") or "", str)
                                 and isinstance(info.get("engine", ""), str)):
        bad("meta.engine_info", "must be an object with engine (a name), fallback_reason (text or null) and "
            "compile_s (a number)")
    for k in _META_LISTS:
        if not isinstance(meta.get(k), list):
            bad(f"meta.{k}", "is missing or not a list")
    labels = meta.get("state_labels")
    if not (isinstance(labels, dict) and all(isinstance(labels.get(k), list) for k in ("x_p", "x_r", "x_c"))):
        bad("meta.state_labels", "must map x_p, x_r and x_c to lists of names")
    for k in ("network_names", "signal_labels", "mu_labels"):
        if not all(isinstance(v, str) for v in meta[k]):
            bad(f"meta.{k}", "must be a list of names (strings)")
    for k in ("node_names", "network_signals"):
        if not all(isinstance(n, list) and all(isinstance(v, str) for v in n) for n in meta[k]):
            bad(f"meta.{k}", "must be a list of lists of names (strings), one list per network")
    if not all(v is None or _is_num(v) for v in meta["mu_underflow"]):
        bad("meta.mu_underflow", "must hold a time (a number) or null per network")
    if not all(isinstance(v, bool) for v in meta["networked"]):
        bad("meta.networked", "must be a list of true/false, one per signal")
    w = meta.get("warnings", [])
    if not (isinstance(w, list) and all(isinstance(x, dict) and isinstance(x.get("code"), str) for x in w)):
        bad("meta.warnings", "must be a list of {code, network, message} objects")
    N, nz, nmu = len(meta["network_names"]), len(meta["signal_labels"]), len(meta["mu_labels"])
    for k in ("node_names", "network_signals", "mu_underflow"):
        if len(meta[k]) != N:
            bad(f"meta.{k}", f"has {len(meta[k])} entries for {N} networks")
    if len(meta["networked"]) != nz:
        bad("meta.networked", f"has {len(meta['networked'])} entries for {nz} signals")
    n = A["t"].shape[0] if A["t"].ndim == 1 else -1
    if n < 0:
        bad("t", f"must be 1-d, has shape {A['t'].shape}")
    widths = {"j": None, "x_p": len(labels["x_p"]), "x_r": len(labels["x_r"]), "x_c": len(labels["x_c"]), "z": nz,
              "zhat": nz, "e": nz, "m": nz, "mu": nmu, "tau": N, "kappa": N, "b": N}
    for k, w in widths.items():
        want = (n,) if w is None else (n, w)
        if A[k].shape != want:
            bad(k, f"has shape {A[k].shape}, expected {want} (from t and the labels in meta)")
    n_ev = A["event_t"].shape
    if len(n_ev) != 1:
        bad("event_t", f"must be 1-d, has shape {n_ev}")
    for k in _ARRAYS:
        if k.startswith("event_") and A[k].shape != n_ev:
            bad(k, f"has shape {A[k].shape}, expected {n_ev} like event_t")
    for k, kinds, what in _DTYPES:                 # before any value is looked at
        if A[k].dtype.kind not in kinds:
            bad(k, f"has dtype {A[k].dtype}, expected {what}")
    for k, allowed in (("event_kind", (0, 1)), ("b", (0, 1))):
        extra = sorted(set(np.unique(A[k]).tolist()) - set(allowed))
        if extra:
            bad(k, f"holds {extra[:5]}, expected only {list(allowed)}"
                + (" (0 sampling, 1 arrival)" if k == "event_kind" else ""))
    for k in ("j", "kappa", "event_j"):
        if A[k].size and A[k].min() < 0:
            bad(k, "holds a negative count")
    if A["event_network"].size and not (0 <= A["event_network"].min() and A["event_network"].max() < N):
        bad("event_network", f"holds a network index outside 0..{N - 1}")
    for i in range(N):
        nodes = A["event_node"][A["event_network"] == i]
        if nodes.size and not (0 <= nodes.min() and nodes.max() < len(meta["node_names"][i])):
            bad("event_node", f"holds a node index outside the {len(meta['node_names'][i])} nodes of network {i}")
    if n == 0 or not np.all(np.isfinite(A["t"])) or np.any(np.diff(A["t"]) < 0):
        bad("t", "must hold at least one point, finite and non-decreasing (hybrid time)")
