"""Quantizers (Assumption 3) and the zoom parameter mu (eq 6-8).

A quantizer ``qbar`` maps ``R^d -> Q``, a finite set, and declares the
constants of Assumption 3 for an input of dimension ``d``: range ``m``, error
bound ``n`` and dead zone ``n0`` such that

i)   ``|z| <= m  =>  |qbar(z) - z| <= n``;
ii)  ``|z| >  m  =>  |qbar(z)| > m - n``;
iii) ``|z| <= n0 =>  qbar(z) = 0``.

The node applies the zoomed quantizer ``q(mu, z) = mu * qbar(z / mu)`` (eq 6);
``mu`` is node state, multiplied by ``Omega`` at every arrival of its network
(eq 8). ``|z| > m * mu`` (Assumption 4 violated) is *saturation*: it is
reported by :func:`zoom_quantize` and counted in the result.

Interface (``Quantizer``)
-------------------------
``quantize(z) -> qbar(z)``, ``constants(dim) -> (m, n, n0)``.

To add a quantizer: a frozen dataclass subclass implementing both, validated
in ``__post_init__``; the conformance tests in ``tests/helpers.py`` then check
Assumption 3 for it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import check_nonnegative, check_positive

__all__ = ["Quantizer", "UniformQuantizer", "Zoom", "zoom_quantize", "QUANTIZERS", "make_quantizer"]


class Quantizer:
    """Base class; see the module docstring."""

    name = "quantizer"
    code = -1                 # the compiled engine's quantizer code; -1: a user quantizer, compiled from quantize

    def quantize(self, z: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def constants(self, dim: int) -> tuple[float, float, float]:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class UniformQuantizer(Quantizer):
    """Componentwise uniform quantizer with a guaranteed Euclidean error bound.

    For a ``d``-dimensional input the step is ``Delta = 2 n / sqrt(d)``, every
    component is rounded to the nearest multiple of ``Delta`` (ties toward
    zero) and clipped to ``K * Delta`` levels with ``K = ceil(m / Delta)``.
    Then Assumption 3 holds with range ``m``, error bound ``n`` and dead zone
    ``n0 = Delta / 2 = n / sqrt(d)``.

    Parameters
    ----------
    error_bound : float
        ``n > 0``, the bound on ``|qbar(z) - z|`` inside the range.
    range : float
        ``m > n``; ``inf`` gives a quantizer that never saturates.

    Examples
    --------
    >>> import numpy as np
    >>> q = UniformQuantizer(error_bound=0.5, range=10.0)
    >>> q.quantize(np.array([0.3, -1.3]))
    array([ 0.        , -1.41421356])
    """

    error_bound: float
    range: float = math.inf
    name = "uniform"
    code = 1

    def __post_init__(self):
        n = check_positive("uniform quantizer", "error_bound", self.error_bound)
        m = check_positive("uniform quantizer", "range", self.range, allow_inf=True)
        if m <= n:
            raise ValueError(f"uniform quantizer: range={m!r} must exceed error_bound={n!r} (Assumption 3)")
        object.__setattr__(self, "error_bound", n)
        object.__setattr__(self, "range", m)

    def step(self, dim: int) -> float:
        """The quantization step for a ``dim``-dimensional input."""
        return 2.0 * self.error_bound / math.sqrt(dim)

    def constants(self, dim):
        return self.range, self.error_bound, self.step(dim) / 2.0

    def quantize(self, z):
        z = np.asarray(z, dtype=float)
        step = self.step(z.size)
        # nearest level, ties toward zero: |z_k| <= step/2 gives exactly 0 (Assumption 3 iii)
        with np.errstate(over="ignore"):         # |z| / step beyond the float range: clipped below, or inf
            k = np.sign(z) * np.ceil(np.abs(z) / step - 0.5)
        if math.isfinite(self.range):
            levels = np.ceil(self.range / step)      # a float: range / step may exceed every integer type
            k = np.clip(k, -levels, levels)
        return k * step + 0.0                          # + 0.0: a level of zero is +0, never -0


@dataclass(frozen=True)
class Zoom:
    """The zoom parameter of one node: ``mu(0) = mu0``, ``mu <- omega * mu`` at arrivals (eq 8).

    Parameters
    ----------
    mu0 : float
        Initial ``mu > 0``.
    omega : float
        ``Omega in (0, 1]``; the paper's rule multiplies ``mu`` by it at every
        arrival event of the network.
    mu_min : float
        Optional floor: ``mu <- max(omega * mu, mu_min)``. ``0`` (default) is
        the paper's rule, under which ``mu`` underflows after a few thousand
        arrivals.
    zoom_out : float or None
        Optional factor ``> 1``: a node whose last quantized sample saturated
        gets ``mu <- zoom_out * mu`` instead (the classic zoom-out of dynamic
        quantization). ``None`` (default) is the paper's rule.
    """

    mu0: float = 1.0
    omega: float = 1.0
    mu_min: float = 0.0
    zoom_out: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "mu0", check_positive("zoom", "mu0", self.mu0))
        w = check_positive("zoom", "omega", self.omega)
        if w > 1:
            raise ValueError(f"zoom: omega={w!r} must lie in (0, 1] (eq 8)")
        object.__setattr__(self, "omega", w)
        object.__setattr__(self, "mu_min", check_nonnegative("zoom", "mu_min", self.mu_min))
        if self.mu_min > self.mu0:
            raise ValueError(f"zoom: mu_min={self.mu_min!r} must not exceed mu0={self.mu0!r}")
        if self.zoom_out is not None:
            zo = check_positive("zoom", "zoom_out", self.zoom_out)
            if zo <= 1:
                raise ValueError(f"zoom: zoom_out={zo!r} must exceed 1")
            object.__setattr__(self, "zoom_out", zo)

    def update(self, mu: float, saturated: bool) -> float:
        """``mu`` after an arrival of the network (eq 8, with the optional policies)."""
        if saturated and self.zoom_out is not None:
            return mu * self.zoom_out
        return max(self.omega * mu, self.mu_min)


#: Below the smallest normal double the zoom parameter has underflowed (docs/paper-notes.md item 11).
MU_UNDERFLOW = float(np.finfo(float).tiny)


def zoom_quantize(quantizer: Quantizer | None, mu: float, z: np.ndarray) -> tuple[np.ndarray, bool]:
    """``mu * qbar(z / mu)`` (eq 6) and whether ``|z| > m * mu`` (saturation).

    ``quantizer=None`` is "no quantization": ``z`` is returned unchanged. Once
    ``mu`` has underflowed (``mu < MU_UNDERFLOW``, the paper's rule drives it
    there after a few thousand arrivals), ``mu qbar(z / mu)`` is undefined and
    its step ``mu * Delta`` is below the resolution of ``z`` itself: ``z`` passes
    unchanged and no saturation is reported (a zoom that has resolved the
    signal completely cannot saturate). The same holds when ``z / mu`` is not
    finite. Both engines follow this rule (docs/paper-notes.md item 11).
    """
    z = np.asarray(z, dtype=float)
    if quantizer is None or mu < MU_UNDERFLOW:
        return z.copy(), False
    m = quantizer.constants(z.size)[0]
    with np.errstate(over="ignore"):             # m * mu beyond the float range is inf: nothing saturates
        saturated = bool(np.linalg.norm(z) > m * mu)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        scaled = z / mu
    if not np.all(np.isfinite(scaled)):
        return z.copy(), saturated
    out = mu * quantizer.quantize(scaled)
    bad = ~np.isfinite(out)                      # a level beyond the float range: the step is negligible there
    out[bad] = z[bad]
    return out, saturated


QUANTIZERS = {"uniform": UniformQuantizer}


def make_quantizer(spec) -> Quantizer | None:
    """``None`` / ``"none"`` (no quantization) or a :class:`Quantizer` instance."""
    if spec is None or (isinstance(spec, str) and spec == "none"):
        return None
    if isinstance(spec, Quantizer):
        return spec
    if isinstance(spec, str):
        raise ValueError(f"quantizer {spec!r} needs parameters; give an instance such as "
                         f"UniformQuantizer(error_bound=..., range=...), or 'none'")
    raise TypeError(f"quantizer must be a Quantizer, 'none' or None, got {spec!r}")
