"""Plant, reference, controller and feedforward descriptions (Section III-A).

Every dynamics or output callable in nqcs has one signature::

    f(t, x, u, params) -> ndarray

``t`` is a float, ``x`` the system's state, shape ``(n_states,)`` (an empty
array for a static system), ``u`` its input, shape ``(n_inputs,)`` (empty when
it has none), ``params`` the system's parameter mapping. ``dynamics`` returns
``dx/dt`` of shape ``(n_states,)``, ``output`` returns ``y`` of shape
``(n_outputs,)``.

Roles in the closed loop (eq 2-4):

* plant ``x_p' = f_p(x_p, u)``, ``y_p = g_p(x_p)``: the output is called with
  ``u = 0`` (no direct feedthrough, as in eq 2);
* reference ``x_r' = f_p(x_r, u_f)``, ``y_r = g_p(x_r)``: by default the plant
  itself, driven by the feedforward ``u_f``;
* controller ``x_c' = f_c(x_c, (y_p^, y_r^))``, ``u_c = g_c(x_c, (y_p^, y_r^))``:
  its input is the received plant and reference outputs stacked; a static
  controller has ``n_states = 0`` and computes ``u_c`` in ``output``;
* feedforward ``u_f``: a static system whose input is the reference state.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np

from .errors import ParamsKeyError

__all__ = ["System", "LinearMap"]


def _names(where: str, what: str, names, n: int, prefix: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{prefix}{k}" for k in range(n))
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ValueError(f"{where}: {what} has {len(names)} entries, expected {n}")
    if len(set(names)) != len(names):
        raise ValueError(f"{where}: {what} {names!r} contains duplicates")
    empty = [k for k, v in enumerate(names) if not v.strip()]
    if empty:
        raise ValueError(f"{where}: {what}[{empty[0]}] is empty; a name is what a signal reference uses "
                         "('yp.<name>')")
    return names


_NONE = object()


class _Watched(dict):
    """A copy of a parameter mapping whose lookup of a missing key raises a ``KeyError`` it keeps."""

    raised = None

    def __missing__(self, key):
        self.raised = KeyError(key)
        raise self.raised


def _missing_param(fn, t, x, u, params):
    """The key ``fn`` asked of ``params`` and did not find, when that lookup's own ``KeyError`` is what
    ``fn`` raised; else ``_NONE``. Called after ``fn(t, x, u, params)`` raised a KeyError: ``fn`` runs again
    on a watched copy (the run itself got ``params`` as they are), so a KeyError of a dict of the function's
    own, of one nested in params, or raised anew after the function caught the first, is not blamed on them."""
    if not isinstance(params, Mapping):
        return _NONE
    watched = _Watched(params)
    try:
        fn(t, x.copy(), u.copy(), watched)
    except KeyError as err:
        if err is watched.raised:
            return err.args[0]
    except Exception:  # noqa: BLE001 - a function that fails otherwise on the copy: its own error stands
        pass
    return _NONE


@dataclass(frozen=True, eq=False)
class LinearMap:
    """The callable ``(t, x, u, params) -> M x + N u``: linear dynamics or output.

    Kept as an object (not a closure) so that systems stay picklable and a
    compiled engine can recognise linear pieces. ``M`` and ``N`` follow the
    rule of :meth:`System.linear`: finite 2-d float matrices (a 1-d input is
    one row) with one row per output of the map; the :class:`System` they are
    given to checks their columns against its states and inputs.
    """

    M: np.ndarray
    N: np.ndarray

    def __post_init__(self):
        # copies: the map owns its matrices, a caller's array changed later does not change the system
        M = _matrix("LinearMap", "M", self.M, allow_empty=True).copy()
        N = _matrix("LinearMap", "N", self.N, allow_empty=True).copy()
        if M.shape[0] != N.shape[0]:
            raise ValueError(f"LinearMap: M has shape {M.shape} and N {N.shape} (a 1-d array is one row); both "
                             "need one row per entry of M x + N u")
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "N", N)

    def __call__(self, t, x, u, params):  # noqa: D102 - signature in module docstring
        return self.M @ x + self.N @ u


def _matrix(where, name, value, *, column=False, allow_empty=False) -> np.ndarray:
    """A finite 2-d float matrix (a 1-d input is one row, or one column with ``column=True``), named in errors."""
    try:
        M = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{where}: {name} must be a matrix of numbers, got {value!r}") from None
    if M.ndim == 1:
        M = M.reshape(-1, 1) if column else M.reshape(1, -1)
    elif M.ndim == 0:
        M = M.reshape(1, 1)
    if M.ndim != 2:
        raise ValueError(f"{where}: {name} must be 2-d, got shape {M.shape}")
    if M.size == 0 and not allow_empty and M.shape[0] * M.shape[1] != 0:
        raise ValueError(f"{where}: {name} is empty")
    bad = np.argwhere(~np.isfinite(M))
    if bad.size:
        r, c = bad[0]
        raise ValueError(f"{where}: {name}[{r}, {c}]={float(M[r, c])!r} must be finite")
    return M


def _check_linear_map(where, what, fn, rows, n_states, n_inputs) -> None:
    """``fn.M`` is ``rows x n_states`` and ``fn.N`` is ``rows x n_inputs``, both finite (named in errors)."""
    r = "n_states" if what == "dynamics" else "n_outputs"
    for name, shape, c in (("M", (rows, n_states), "n_states"), ("N", (rows, n_inputs), "n_inputs")):
        M = _matrix(where, f"{what} {name}", getattr(fn, name), allow_empty=True)  # again: arrays are mutable
        if M.shape != shape:
            raise ValueError(f"{where}: {what} is a LinearMap whose {name} has shape {M.shape}, expected {shape} "
                             f"({r} x {c})")


@dataclass(frozen=True, eq=False)
class System:
    """An input-output system ``x' = dynamics(t, x, u, params)``, ``y = output(t, x, u, params)``.

    Parameters
    ----------
    n_states, n_inputs, n_outputs : int
        Dimensions; ``n_states = 0`` makes a static system (then ``dynamics``
        must be ``None``).
    output : callable
        ``output(t, x, u, params) -> (n_outputs,)``.
    dynamics : callable or None
        ``dynamics(t, x, u, params) -> (n_states,)``.
    params : mapping
        Passed unchanged to both callables.
    state_names, input_names, output_names : sequence of str, optional
        Labels used in results, plots and signal references (``"yp.q11"``).
    name : str
        Used in error messages.

    Examples
    --------
    >>> import numpy as np
    >>> s = System.linear([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2), np.zeros((2, 1)))
    >>> s.n_states, s.n_inputs, s.n_outputs
    (2, 1, 2)
    """

    n_states: int
    n_inputs: int
    n_outputs: int
    output: Callable
    dynamics: Callable | None = None
    params: Mapping = field(default_factory=dict)
    state_names: Sequence[str] | None = None
    input_names: Sequence[str] | None = None
    output_names: Sequence[str] | None = None
    name: str = "system"

    def __post_init__(self):
        where = f"system '{self.name}'"
        for attr in ("n_states", "n_inputs", "n_outputs"):
            v = getattr(self, attr)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"{where}: {attr} must be an integer, got {v!r}")
            if v < 0:
                raise ValueError(f"{where}: {attr}={v} must be non-negative")
            object.__setattr__(self, attr, int(v))
        if not callable(self.output):
            raise TypeError(f"{where}: output must be callable f(t, x, u, params), got {self.output!r}")
        if self.n_states > 0 and not callable(self.dynamics):
            raise TypeError(f"{where}: dynamics must be callable f(t, x, u, params) when n_states={self.n_states}")
        if self.n_states == 0 and self.dynamics is not None:
            raise ValueError(f"{where}: a static system (n_states=0) takes dynamics=None")
        if not isinstance(self.params, Mapping):
            raise TypeError(f"{where}: params must be a mapping, got {type(self.params).__name__}")
        for what, fn, rows in (("dynamics", self.dynamics, self.n_states), ("output", self.output, self.n_outputs)):
            if isinstance(fn, LinearMap):
                _check_linear_map(where, what, fn, rows, self.n_states, self.n_inputs)
        object.__setattr__(self, "state_names", _names(where, "state_names", self.state_names, self.n_states, "x"))
        object.__setattr__(self, "input_names", _names(where, "input_names", self.input_names, self.n_inputs, "u"))
        object.__setattr__(self, "output_names", _names(where, "output_names", self.output_names, self.n_outputs, "y"))

    # -- evaluation (used by the reference engine) -------------------------------------
    def f(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Evaluate ``dynamics`` (zero-length for a static system); a wrong length raises, naming the system."""
        if self.n_states == 0:
            return np.empty(0)
        return self._sized("dynamics", t, np.asarray(self.dynamics(t, x, u, self.params), dtype=float),
                           self.n_states)

    def h(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Evaluate ``output``; a wrong length raises, naming the system."""
        return self._sized("output", t, np.asarray(self.output(t, x, u, self.params), dtype=float), self.n_outputs)

    def _sized(self, what, t, out, n):
        if out.size != n:
            raise ValueError(f"system '{self.name}': {what}(t, x, u, params) returned shape {out.shape} at "
                             f"t={float(t)!r}, expected ({n},)")
        return out.reshape(n)

    def check(self, role: str, t: float, x: np.ndarray, u: np.ndarray) -> None:
        """Call both functions once and raise if a returned shape is wrong."""
        where = f"{role} '{self.name}'"
        for what, fn, n in (("dynamics", self.dynamics, self.n_states), ("output", self.output, self.n_outputs)):
            if fn is None:
                continue
            try:
                out = fn(t, x, u, self.params)
            except KeyError as err:
                key = _missing_param(fn, t, x, u, self.params)
                if key is _NONE:
                    raise
                given = ", ".join(sorted(map(repr, self.params))) or "none"
                raise ParamsKeyError(f"{where}: {what}(t, x, u, params) reads params[{key!r}], which is not "
                                     f"given (params: {given})") from err
            out = np.asarray(out, dtype=float)
            if out.size != n:
                raise ValueError(f"{where}: {what}(t, x, u, params) returned shape {out.shape}, expected ({n},)")

    # -- shortcuts ------------------------------------------------------------------------
    @classmethod
    def linear(cls, A, B, C, D=None, *, name: str = "linear", **names) -> "System":
        """State space ``x' = A x + B u``, ``y = C x + D u`` (``D`` defaults to zero).

        A static gain is ``A`` of shape ``(0, 0)``, e.g. ``System.static_gain(K)``.
        """
        where = f"system '{name}'"
        A = _matrix(where, "A", A, allow_empty=True)
        A = A if A.size else np.zeros((0, 0))
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"{where}: A must be square, got shape {A.shape}")
        B = _matrix(where, "B", B, column=n > 0, allow_empty=n == 0)
        if n == 0:
            B = np.zeros((0, B.shape[-1] if B.ndim == 2 else 0))
        elif B.shape[0] != n:
            raise ValueError(f"{where}: B has shape {B.shape}; it needs {n} rows, one per state (A is {n}x{n})")
        m = B.shape[1]
        if n:
            C = _matrix(where, "C", C)
            if C.shape[1] != n:
                raise ValueError(f"{where}: C has shape {C.shape}; it needs {n} columns, one per state (A is {n}x{n})")
        else:
            C = np.zeros((np.atleast_2d(np.asarray(D)).shape[0] if D is not None else 0, 0))
        p = C.shape[0]
        if D is None:
            D = np.zeros((p, m))
        else:
            D = _matrix(where, "D", D)
            if D.shape != (p, m):
                raise ValueError(f"{where}: D has shape {D.shape}, expected ({p}, {m}) (outputs x inputs)")
        return cls(n_states=n, n_inputs=m, n_outputs=p, output=LinearMap(C, D),
                   dynamics=LinearMap(A, B) if n else None, name=name, **names)

    @classmethod
    def static_gain(cls, K, *, name: str = "gain", **names) -> "System":
        """The static map ``y = K u``."""
        K = _matrix(f"system '{name}'", "K", K)
        p, m = K.shape
        return cls(n_states=0, n_inputs=m, n_outputs=p, output=LinearMap(np.zeros((p, 0)), K),
                   name=name, **names)

    @classmethod
    def from_statespace(cls, ss, *, name: str | None = None) -> "System":
        """A :class:`System` from a python-control ``StateSpace`` (continuous time), or anything with ``A, B, C, D``."""
        dt = getattr(ss, "dt", 0)
        if dt not in (0, None):
            raise ValueError(f"state space {name or ''}: dt={dt!r}; nqcs needs a continuous-time system (dt = 0)")
        names = {}
        for attr, key, n in (("state_labels", "state_names", "nstates"), ("input_labels", "input_names", "ninputs"),
                             ("output_labels", "output_names", "noutputs")):
            labels = getattr(ss, attr, None)
            if labels is not None and len(labels) == getattr(ss, n, -1):
                names[key] = [str(v) for v in labels]
        A, B, C, D = (np.asarray(getattr(ss, k), dtype=float) for k in "ABCD")
        return cls.linear(A, B, C, D, name=name or str(getattr(ss, "name", "state space")), **names)

    @property
    def is_linear(self) -> bool:
        """True when both maps are :class:`LinearMap` objects."""
        return isinstance(self.output, LinearMap) and (self.dynamics is None or isinstance(self.dynamics, LinearMap))
