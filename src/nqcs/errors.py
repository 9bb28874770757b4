"""Status codes and exceptions shared by every nqcs module.

The simulation kernels never raise for a *run* that goes wrong (a diverging
state, say): they return one of the status codes below and the front door
(:func:`nqcs.simulate`) turns it into ``result.status`` / ``result.message``.
Bad *input* raises at once: ``ValueError`` for a bad value, ``TypeError`` for
a wrong kind, always naming the culprit and the value.
"""
from __future__ import annotations

import math
from enum import IntEnum

__all__ = [
    "ProblemsError",
    "Status",
    "STATUS_SUCCESS",
    "STATUS_DIVERGED",
    "STATUS_NAMES",
    "NQCSError",
    "CompileNotice",
    "TooLargeError",
    "ParamsKeyError",
    "PieceReturnError",
    "check_finite",
    "check_positive",
    "check_nonnegative",
    "check_in_range",
    "fmt_pair",
]

class Status(IntEnum):
    """Every code a kernel returns, in one place (the reference engine, the compiled one, the front door).

    ``SUCCESS`` and ``DIVERGED`` end a run and become ``result.status``; the others are turned into
    an exception by the front door (``message`` says why).
    """

    SUCCESS = 0            #: the run reached ``t_final``
    DIVERGED = 1           #: a state became non-finite or its norm passed ``max_norm``
    EVENT_ORDER = 2        #: an event preceded the current time (excluded by Assumption 2's timing laws)
    NONFINITE_SIGNAL = 3   #: a networked signal was not finite at a sampling instant
    NONFINITE_GAMMA = 4    #: the trigger's Gamma_i was not finite
    CANCELLED = 5          #: stopped by Ctrl-C (the worker thread's cancel flag)
    INVALID_NODE = 6       #: a user protocol chose a node outside 0 .. ell_i - 1
    QUANTIZER_FAULT = 7    #: a user quantizer returned another length than its input, or NaN for a finite one

    @property
    def label(self) -> str:
        return self.name.lower().replace("_", "-")

    @property
    def ends_run(self) -> bool:
        """``True`` for the statuses a result records (``success``, ``diverged``)."""
        return self in (Status.SUCCESS, Status.DIVERGED)


#: The run reached ``t_final``.
STATUS_SUCCESS = Status.SUCCESS
#: A state became non-finite or its norm passed ``max_norm``.
STATUS_DIVERGED = Status.DIVERGED

#: The statuses a result records, by code (``result.status``).
STATUS_NAMES = {int(s): s.label for s in Status if s.ends_run}


class CompileNotice(UserWarning):
    """nqcs is compiling a kernel for the first time on this machine (once: later processes load it)."""


class NQCSError(RuntimeError):
    """A run-time failure that is not the user's input (reserved for engines)."""


class ParamsKeyError(KeyError):
    """A system's function reads a parameter its ``params`` do not give (found when the model is built).

    A ``KeyError`` (what the function raised), whose message names the system, the function, the key and
    the keys there are.
    """

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class PieceReturnError(TypeError):
    """A W or phi of ``PaperETM`` returned something other than one number (a bool, an array, ``None``).

    The reference engine adds the network and the time to the message; a ``TypeError`` of the user's own
    code passes as it was raised.
    """


class TooLargeError(ValueError, MemoryError):
    """A run that would need more memory than the machine has; refused before it starts.

    A ``ValueError`` (the input asks for too much) and a ``MemoryError`` (what it
    would have become). The message gives the estimate and what to change.
    """


def _is_real(value) -> bool:
    if isinstance(value, (str, bytes, bool)):     # "0.1" is text, True is not a number here
        return False
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return not isinstance(value, bool)


def check_finite(where: str, name: str, value) -> float:
    """Return ``float(value)``; raise if it is not a finite real number."""
    if not _is_real(value):
        raise TypeError(f"{where}: {name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{where}: {name}={v!r} must be finite")
    return v


def check_positive(where: str, name: str, value, *, allow_inf: bool = False) -> float:
    """Return ``float(value)``; raise unless it is > 0 (and finite unless allowed)."""
    if not _is_real(value):
        raise TypeError(f"{where}: {name} must be a real number, got {value!r}")
    v = float(value)
    if math.isnan(v) or v <= 0 or (math.isinf(v) and not allow_inf):
        raise ValueError(f"{where}: {name}={v!r} must be positive" + ("" if allow_inf else " and finite"))
    return v


def check_nonnegative(where: str, name: str, value) -> float:
    """Return ``float(value)``; raise unless it is finite and >= 0."""
    v = check_finite(where, name, value)
    if v < 0:
        raise ValueError(f"{where}: {name}={v!r} must be non-negative")
    return v


def check_in_range(where: str, name: str, value, lo: float, hi: float, *,
                   lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``float(value)``; raise unless it lies in the stated interval."""
    v = check_finite(where, name, value)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        interval = f"{'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        raise ValueError(f"{where}: {name}={v!r} must lie in {interval}")
    return v


def fmt_pair(value: float, bound: float) -> tuple[str, str]:
    """``value`` and ``bound`` for a message: short (``.6g``) unless that makes them look equal, then in full."""
    a, b = f"{value:.6g}", f"{bound:.6g}"
    return (repr(float(value)), repr(float(bound))) if a == b and value != bound else (a, b)


class ProblemsError(ValueError):
    """An invalid input file; ``errors`` lists ``"path: problem"`` strings, one per problem."""

    def __init__(self, source: str, errors: list[str]):
        self.source = source
        self.errors = list(errors)
        super().__init__(f"{source}: {len(errors)} problem(s)\n" + "\n".join(f"  {e}" for e in self.errors))
