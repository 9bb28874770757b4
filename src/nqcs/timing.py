"""Sampling-interval and delay laws (Assumption 2).

For network ``i`` the sampling intervals satisfy ``eps_i <= h <= T_i`` and the
delays ``0 <= tau <= min(Delta_i, h)``. The *bounds* belong to the network
(:class:`nqcs.Network` validates them and names the network in errors); a
*law* says how each interval and delay is chosen inside them.

Interface (``TimingLaw``)
-------------------------
``check(bounds, where)``
    raise ``ValueError`` if the law cannot honour ``bounds``;
``draws(bounds, rng)``
    an iterator of ``(interval, delay)`` pairs, one per sampling instant.

Event times never depend on the state, so the engine draws a whole schedule
before it integrates (:func:`schedule`) and never locates events by root
finding.

To add a law: subclass :class:`TimingLaw` as a frozen dataclass holding its
parameters, implement ``check`` and ``draws``, and register it in ``LAWS``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from .errors import check_finite, check_nonnegative, check_positive

__all__ = ["arrival_times", "Bounds", "TimingLaw", "Constant", "Uniform", "Trace", "LAWS", "make_law", "schedule"]


@dataclass(frozen=True)
class Bounds:
    """Assumption 2 for one network: ``eps <= h <= T``, ``0 <= delay <= min(Delta, h)``.

    ``eps`` may be ``None`` when the law needs no lower bound (constant or
    trace laws); it must then lie in ``(0, T)`` when given.
    """

    T: float
    Delta: float = 0.0
    eps: float | None = None
    where: str = "network"

    def __post_init__(self):
        w = self.where
        T = check_finite(w, "T", self.T)
        if T <= 0:
            raise ValueError(f"{w}: MASP T={T!r} must be positive")
        D = check_finite(w, "Delta", self.Delta)
        if D < 0:
            raise ValueError(f"{w}: MAD Delta={D!r} must be non-negative")
        if D > T:
            raise ValueError(f"{w}: delay bound Delta={D!r} must not exceed the sampling bound T={T!r}")
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "Delta", D)
        if self.eps is not None:
            e = check_finite(w, "eps", self.eps)
            if e <= 0:
                raise ValueError(f"{w}: minimal interval eps={e!r} must be positive")
            if e >= T:
                raise ValueError(f"{w}: minimal interval eps={e!r} must be smaller than T={T!r}")
            object.__setattr__(self, "eps", e)

    @property
    def h_min(self) -> float:
        """The smallest admissible interval (``eps``, or 0 when not given)."""
        return 0.0 if self.eps is None else self.eps


class TimingLaw:
    """Base class of timing laws; see the module docstring for the interface."""

    name = "law"

    def check(self, bounds: Bounds, where: str) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def draws(self, bounds: Bounds, rng: np.random.Generator) -> Iterator[tuple[float, float]]:  # pragma: no cover
        raise NotImplementedError

    def max_samples(self, bounds: Bounds, t_final: float, tau0: float = 0.0) -> float:
        """An upper bound on the sampling instants in ``[0, t_final]`` (for memory estimates).

        The default uses the smallest interval the law may draw (``min_interval``,
        else ``eps``); ``inf`` when neither is known.
        """
        h = self.min_interval(bounds) if hasattr(self, "min_interval") else bounds.eps
        if h is None or not h > 0:
            return math.inf
        return math.floor((t_final + tau0) / h) + 2


@dataclass(frozen=True)
class Constant(TimingLaw):
    """Every interval is ``period`` and every delay ``delay``; ``None`` means the bound (T, Delta).

    This is the paper's simulation setting ("the transmission intervals and
    the transmission delays are constants").
    """

    period: float | None = None
    delay: float | None = None
    name = "constant"

    def __post_init__(self):
        if self.period is not None:
            object.__setattr__(self, "period", check_positive("timing 'constant'", "period", self.period))
        if self.delay is not None:
            object.__setattr__(self, "delay", check_nonnegative("timing 'constant'", "delay", self.delay))

    def values(self, bounds: Bounds) -> tuple[float, float]:
        """The interval and delay this law uses under ``bounds``."""
        return (bounds.T if self.period is None else self.period,
                bounds.Delta if self.delay is None else self.delay)

    def check(self, bounds, where):
        h, d = self.values(bounds)
        if h > bounds.T:
            raise ValueError(f"{where}: timing period={h!r} exceeds the MASP T={bounds.T!r}")
        if bounds.eps is not None and h < bounds.eps:
            raise ValueError(f"{where}: timing period={h!r} is below eps={bounds.eps!r}")
        if d > min(bounds.Delta, h):
            raise ValueError(f"{where}: timing delay={d!r} exceeds min(Delta, h)={min(bounds.Delta, h)!r}")

    def draws(self, bounds, rng):
        h, d = self.values(bounds)
        while True:
            yield h, d

    def min_interval(self, bounds):
        return self.values(bounds)[0]

    def mean_interval(self, bounds):
        """The average interval (sizes the blocks :func:`schedule` draws)."""
        return self.values(bounds)[0]

    def block(self, bounds, rng, n):
        """``n`` draws at once (the same values as :meth:`draws`)."""
        h, d = self.values(bounds)
        return np.full(n, h), np.full(n, d)


@dataclass(frozen=True)
class Uniform(TimingLaw):
    """Intervals uniform on ``[eps, T]``; delays uniform on ``[0, min(Delta, h)]``.

    Needs ``eps`` in the network's bounds. Draws come from the network's own
    seeded generator, so a run is reproducible from its seed.
    """

    name = "uniform"

    def check(self, bounds, where):
        if bounds.eps is None:
            raise ValueError(f"{where}: timing 'uniform' needs the minimal interval eps (0 < eps < T)")

    def draws(self, bounds, rng):
        eps, T, D = bounds.eps, bounds.T, bounds.Delta
        while True:
            h = eps + (T - eps) * rng.random()        # what rng.uniform(eps, T) computes
            yield h, min(D, h) * rng.random()

    def min_interval(self, bounds):
        return bounds.eps

    def mean_interval(self, bounds):
        """The average interval, ``(eps + T)/2`` (sizes the blocks :func:`schedule` draws)."""
        return 0.5 * (bounds.eps + bounds.T)

    def max_samples(self, bounds, t_final, tau0=0.0):
        """A realistic bound: intervals average ``(eps + T)/2``; 5 standard deviations of the count above it."""
        mean = 0.5 * (bounds.eps + bounds.T)
        sd = (bounds.T - bounds.eps) / math.sqrt(12.0)
        n = (t_final + tau0) / mean
        return math.floor(n + 5.0 * math.sqrt(max(n, 1.0)) * sd / mean) + 3

    def block(self, bounds, rng, n):
        """``n`` draws at once: bit for bit the values :meth:`draws` gives from the same generator."""
        u = rng.random(2 * n)
        eps, T, D = bounds.eps, bounds.T, bounds.Delta
        h = eps + (T - eps) * u[0::2]
        return h, np.minimum(D, h) * u[1::2]


@dataclass(frozen=True, eq=False)
class Trace(TimingLaw):
    """Recorded intervals and delays, used in order; ``repeat=True`` cycles them.

    ``intervals[k]`` is the time from sample ``k-1`` (or from the start) to
    sample ``k``; ``delays[k]`` is the delay of sample ``k``. Each delay must
    not exceed ``Delta`` nor the interval that follows its sample,
    ``intervals[k+1]`` (``intervals[0]`` for the last one when repeating), so
    that every arrival precedes the next sampling instant (Assumption 2).
    """

    intervals: Sequence[float]
    delays: Sequence[float] | None = None
    repeat: bool = False
    name = "trace"

    def __post_init__(self):
        h = np.asarray(self.intervals, dtype=float).ravel()
        d = np.zeros_like(h) if self.delays is None else np.asarray(self.delays, dtype=float).ravel()
        if h.size == 0:
            raise ValueError("timing 'trace': intervals must not be empty")
        if d.shape != h.shape:
            raise ValueError(f"timing 'trace': {d.size} delays given for {h.size} intervals")
        for what, arr in (("intervals", h), ("delays", d)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise ValueError(f"timing 'trace': {what}[{bad[0]}]={arr[bad[0]]!r} must be finite")
        object.__setattr__(self, "intervals", h)
        object.__setattr__(self, "delays", d)

    def check(self, bounds, where):
        h, d = self.intervals, self.delays
        h_next = np.append(h[1:], h[0] if self.repeat else np.inf)
        checks = (
            (h <= 0, "intervals", "must be positive"),
            (h > bounds.T, "intervals", f"exceeds the MASP T={bounds.T!r}"),
            (h < bounds.h_min, "intervals", f"is below eps={bounds.eps!r}"),
            (d < 0, "delays", "must be non-negative"),
            (d > bounds.Delta, "delays", f"exceeds the MAD Delta={bounds.Delta!r}"),
            (d > h_next, "delays", "exceeds the next interval (the arrival would follow the next sample)"),
        )
        for mask, what, why in checks:
            bad = np.flatnonzero(mask)
            if bad.size:
                k = bad[0]
                arr = h if what == "intervals" else d
                raise ValueError(f"{where}: trace {what}[{k}]={float(arr[k])!r} {why}")

    def max_samples(self, bounds, t_final, tau0=0.0):
        """Exact up to one: whole cycles of the trace, then its partial sums."""
        h = self.intervals
        total = float(h.sum())
        span = t_final + tau0
        if not self.repeat:
            return int(np.searchsorted(np.cumsum(h), span, side="right")) + 1
        cycles = math.floor(span / total)
        rest = span - cycles * total
        return cycles * h.size + int(np.searchsorted(np.cumsum(h), rest, side="right")) + 2

    def draws(self, bounds, rng):
        # schedule() pairs each delay with the interval after its sample: shift by one
        h, d = self.intervals.tolist(), self.delays.tolist()
        yield h[0], 0.0
        while True:
            yield from zip(h[1:], d[:-1])
            if not self.repeat:
                yield math.inf, d[-1]      # sentinel: the trace ends after the last sample
                return
            yield h[0], d[-1]


LAWS = {"constant": Constant, "uniform": Uniform}


def make_law(law) -> TimingLaw:
    """A law from a name (``"constant"``, ``"uniform"``) or an instance."""
    if isinstance(law, TimingLaw):
        return law
    if isinstance(law, str):
        try:
            return LAWS[law]()
        except KeyError:
            raise ValueError(f"unknown timing law {law!r}; valid names: {sorted(LAWS)}") from None
    raise TypeError(f"timing must be a TimingLaw or one of {sorted(LAWS)}, got {law!r}")


def _accumulate_py(h, d, s, comp, t_final, start):
    """Neumaier-compensated running sum of the intervals ``h[start:]`` from ``(s, comp)``.

    Returns the instants ``<= t_final`` and, for each, the index of its delay
    (the pair after it), plus the sum's state; the pure-Python twin of the
    compiled :func:`_accumulate_loop`.
    """
    times = []
    t = s + comp
    k = start
    while k < h.size and t <= t_final:
        times.append(t)
        hk = h[k]
        tnew = s + hk
        comp += (s - tnew) + hk if abs(s) >= abs(hk) else (hk - tnew) + s
        s = tnew
        t = s + comp
        k += 1
    return times, s, comp, k


def schedule(law: TimingLaw, bounds: Bounds, rng: np.random.Generator, t_final: float,
             tau0: float = 0.0, where: str = "network") -> tuple[np.ndarray, np.ndarray]:
    """Sampling instants in ``[0, t_final]`` and the delay of each.

    A law yields pairs ``(h, d)`` with ``d <= min(Delta, h)``. The first pair
    gives the first instant, ``max(h_1 - tau0, 0)`` (the timer starts at
    ``tau0``); every later pair ``(h, d)`` gives the delay ``d`` of the current
    instant and the interval ``h`` to the next one. So each delay is bounded by
    the interval that *follows* its sample, and every arrival comes no later
    than the network's next sampling instant (Assumption 2).

    Instants are accumulated with Neumaier's compensated sum, so that a
    constant period ``h`` gives the correctly rounded ``k*h`` and no sample is
    lost or gained at the horizon by rounding. An instant equal to ``t_final``
    is included. Laws with a ``block(bounds, rng, n)`` method (constant,
    uniform) are drawn in blocks, with the same values as one by one; a block
    covers what is left of the horizon at the law's ``mean_interval`` (plus 5 %),
    at most ``_MAX_BLOCK`` draws, and the next block is drawn only if the
    horizon is not reached: the memory follows the real sample count, not
    ``t_final / eps``.

    A delay equal to its interval (``d = h``, legal by Assumption 2) is returned
    as the float difference of the two instants, so that ``t_j + tau_j`` lands
    exactly on ``t_{j+1}`` (:func:`arrival_times` then guarantees the order).
    """
    if hasattr(law, "block"):
        mean = law.mean_interval(bounds) if hasattr(law, "mean_interval") else law.min_interval(bounds)
        n_block = _block_size(t_final + tau0, mean)
        first = True
        s = comp = 0.0
        times, delays, full = [], [], []
        while True:
            h, d = law.block(bounds, rng, n_block)
            if first:
                s = max(float(h[0]) - tau0, 0.0)
                h, d = h[1:], d[1:]
                first = False
            ts, s, comp, k = _accumulate(h, t_final, s, comp)
            times.append(ts)
            delays.append(d[:k])
            full.append(d[:k] >= h[:k])
            if k < h.size:          # the horizon was passed inside this block
                break
            n_block = _block_size(t_final - (s + comp), mean)   # what is left of the horizon
        return _exact_full_delays(np.concatenate(times), np.concatenate(delays), np.concatenate(full))
    times, delays, full = [], [], []
    it = iter(law.draws(bounds, rng))
    try:
        h, _ = next(it)
    except StopIteration:  # pragma: no cover - laws never start empty
        raise ValueError(f"{where}: the timing law produced no interval") from None
    s, comp = max(h - tau0, 0.0), 0.0   # Neumaier running sum of the intervals
    t = s
    while t <= t_final:
        try:
            h, d = next(it)
        except StopIteration:  # pragma: no cover - Trace ends with a sentinel
            raise ValueError(f"{where}: the timing law ended before the horizon") from None
        if math.isinf(h) and t < t_final:
            raise ValueError(f"{where}: the timing trace ends at t={t!r}, before the horizon t_final={t_final!r}"
                             " (give a longer trace or repeat=True)")
        times.append(t)
        delays.append(d)
        full.append(d >= h)
        tnew = s + h
        comp += (s - tnew) + h if abs(s) >= abs(h) else (h - tnew) + s
        s = tnew
        t = s + comp
    return _exact_full_delays(np.asarray(times, dtype=float), np.asarray(delays, dtype=float),
                              np.asarray(full, dtype=bool))


#: The most draws :func:`schedule` takes at once (a uniform block of this size holds about 128 MiB).
_MAX_BLOCK = 1 << 22


def _block_size(span: float, mean: float) -> int:
    """Draws for ``span`` of the horizon at the average interval ``mean``: 5 % and 16 more, 64 to ``_MAX_BLOCK``."""
    if not (mean > 0 and math.isfinite(span / mean)):
        return _MAX_BLOCK
    return int(min(max(math.ceil(1.05 * max(span, 0.0) / mean) + 16, 64), _MAX_BLOCK))


def _exact_full_delays(times, delays, full):
    """Where a delay equals its interval, make it the float difference of the instants (see :func:`schedule`)."""
    k = np.flatnonzero(full[:-1])
    if k.size:
        delays = delays.copy()
        delays[k] = times[k + 1] - times[k]
    return times, delays


def arrival_times(times: np.ndarray, delays: np.ndarray) -> np.ndarray:
    """The arrival instants ``r_j = t_j + tau_j`` of a :func:`schedule`, never after the next sampling instant.

    Assumption 2 allows ``tau_j = h_j``: the arrival then coincides with the next
    sample. In floating point ``t_j + (t_{j+1} - t_j)`` can exceed ``t_{j+1}`` by
    one rounding unit, so the arrival is set to ``min(t_j + tau_j, t_{j+1})``
    here, once; the engines order an arrival and a sample at the same instant
    arrival first (docs/paper-notes.md item 6), by construction and not by a
    float comparison of sums.
    """
    arr = np.asarray(times, dtype=float) + np.asarray(delays, dtype=float)
    if arr.size > 1:
        np.minimum(arr[:-1], times[1:], out=arr[:-1])
    return arr


def _accumulate_loop(h, t_final, s, comp, out):
    """Neumaier-compensated running sum, compiled by :func:`_accumulate` (the twin of :func:`_accumulate_py`).

    Writes the instants ``<= t_final`` into ``out``; returns ``(count, s, comp, k)`` with
    ``k`` the number of intervals consumed.
    """
    t = s + comp
    k = 0
    n = 0
    while k < h.size and t <= t_final:
        out[n] = t
        n += 1
        hk = h[k]
        tnew = s + hk
        if abs(s) >= abs(hk):
            comp += (s - tnew) + hk
        else:
            comp += (hk - tnew) + s
        s = tnew
        t = s + comp
        k += 1
    return n, s, comp, k


_COMPILED: dict = {}      # the numba form of _accumulate_loop, made on first use (cached on disk by numba)


def _accumulate(h, t_final, s, comp):
    """Instants from the compensated running sum (compiled when numba is there); see :func:`_accumulate_py`."""
    acc = _COMPILED.get("accumulate")
    if acc is None:
        try:
            from numba import njit
        except ImportError:  # pragma: no cover - numba is a dependency
            ts, s, comp, k = _accumulate_py(h, np.zeros(0), s, comp, t_final, 0)
            return np.asarray(ts, dtype=float), s, comp, k
        acc = _COMPILED.setdefault("accumulate", njit(cache=True)(_accumulate_loop))
    out = np.empty(h.size + 1)
    n, s, comp, k = acc(np.ascontiguousarray(h, dtype=float), float(t_final), float(s), float(comp), out)
    return out[:n], s, comp, k
