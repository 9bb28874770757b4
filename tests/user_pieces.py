"""User pieces written as a user would (plain functions and component subclasses), for the compiled engine.

Each reads the layout only through its array fields and nqcs.e_eta / nqcs.eta, so that the same code
runs in the reference engine (a NetworkLayout) and in the compiled one (a PackedLayout).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

import nqcs
from nqcs.protocols import Protocol
from nqcs.quantizers import Quantizer
from nqcs.triggers import Trigger


def example_w(e, mu, m, kappa, b, layout):
    """Section V's W = omega |e_a| + |mu| with e_a = (e_eta, e_c) and omega = 0.1, as a plain function."""
    ea = np.concatenate((nqcs.e_eta(e, layout), e[layout.uc]))
    return 0.1 * np.sqrt(np.sum(ea * ea)) + np.sqrt(np.sum(mu * mu))


def objmode_w(e, mu, m, kappa, b, layout):
    """example_w with its sum in an object-mode block: numba compiles it, but cannot inline it into a caller."""
    ea = np.concatenate((nqcs.e_eta(e, layout), e[layout.uc]))
    with numba.objmode(s="float64"):
        s = float(np.sum(ea * ea))
    return 0.1 * np.sqrt(s) + np.sqrt(np.sum(mu * mu))


def tracking_phi(z, layout):
    """phi = |eta_i|^2 (the built-in TrackingErrorPhi), as a plain function."""
    d = nqcs.eta(z, layout)
    return np.sum(d * d)


def nan_w(e, mu, m, kappa, b, layout):
    return math.nan if kappa >= 2 else 1.0


def array_w(e, mu, m, kappa, b, layout):
    return e * 2.0


def raising_w(e, mu, m, kappa, b, layout):
    if kappa >= 1:
        raise ValueError("my W refuses kappa >= 1")
    return 1.0


@dataclass(frozen=True)
class EnergyTrigger(Trigger):
    """Transmit iff |e_i|^2 >= threshold (a user trigger with one field)."""

    threshold: float

    def evaluate(self, z, e, mu, m, kappa, layout):
        return float(e @ e) - self.threshold


@dataclass(frozen=True)
class SampleCycle(Protocol):
    """Node ``s mod ell`` at the s-th sampling instant (state: the sample counter, an int)."""

    def init_state(self, n_nodes):
        return 0

    def select(self, state, kappa, node_errors):
        return state % len(node_errors), state + 1


@dataclass(frozen=True)
class LeastRecent(Protocol):
    """The node that was chosen longest ago (state: a float array of last-chosen sample numbers)."""

    def init_state(self, n_nodes):
        return np.arange(n_nodes, dtype=float) - n_nodes        # node 0 was chosen longest ago

    def select(self, state, kappa, node_errors):
        node = int(np.argmin(state))
        state[node] = np.max(state) + 1.0
        return node, state


@dataclass(frozen=True)
class AlwaysFirst(Protocol):
    """Always node 0 (a Round-Robin that is wrong; stateless)."""

    def select(self, state, kappa, node_errors):
        return 0, state


@dataclass(frozen=True)
class OutOfRange(Protocol):
    def select(self, state, kappa, node_errors):
        return len(node_errors), state


@dataclass(frozen=True)
class GridQuantizer(Quantizer):
    """Round every component to the nearest multiple of ``step`` (range ``m``)."""

    step: float
    m: float = 10.0

    def quantize(self, z):
        return np.round(z / self.step) * self.step

    def constants(self, dim):
        return self.m, self.step * math.sqrt(dim) / 2.0, 0.0


def inf_phi(z, layout):
    return math.inf


@dataclass(frozen=True)
class SlowZoom(nqcs.Zoom):
    """A Zoom subclass with its own rule (the compiled engine runs Zoom's: this one falls back)."""

    def update(self, mu, saturated):
        return 0.5 * mu


def bool_w(e, mu, m, kappa, b, layout):
    return bool(e[0] > 0.0)


@dataclass(frozen=True)
class NaNQuantizer(Quantizer):
    """Returns NaN for a negative first entry (a user's bug)."""

    def quantize(self, z):
        out = np.round(z * 10.0) / 10.0
        if z[0] < 0.0:
            out[0] = math.nan
        return out

    def constants(self, dim):
        return math.inf, 0.05 * math.sqrt(dim), 0.0


@dataclass(frozen=True)
class ShortQuantizer(Quantizer):
    def quantize(self, z):
        return z[:-1].copy()

    def constants(self, dim):
        return math.inf, 0.1, 0.0


@dataclass(frozen=True)
class LateShortQuantizer(Quantizer):
    """The input's length at the trial points, one entry short once the first entry is below -0.3 (a user's bug
    that only a run finds)."""

    def quantize(self, z):
        out = np.round(z * 10.0) / 10.0
        return out[:-1].copy() if z[0] < -0.3 else out

    def constants(self, dim):
        return math.inf, 0.05 * math.sqrt(dim), 0.0


# pieces with *args: numba compiles them, its inliner cannot inline them (they are called)
def star_w(e, mu, m, kappa, *rest):
    ea = np.concatenate((nqcs.e_eta(e, rest[1]), e[rest[1].uc]))
    return 0.1 * np.sqrt(np.sum(ea * ea)) + np.sqrt(np.sum(mu * mu))


def star_phi(z, *rest):
    d = nqcs.eta(z, rest[0])
    return np.sum(d * d)


@dataclass(frozen=True)
class StarTrigger(Trigger):
    threshold: float

    def evaluate(self, z, e, *rest):
        return float(e @ e) - self.threshold


@dataclass(frozen=True)
class StarCycle(Protocol):
    def init_state(self, n_nodes):
        return 0

    def select(self, state, *rest):
        return state % len(rest[1]), state + 1


@dataclass(frozen=True)
class StarGrid(Quantizer):
    step: float
    m: float = 10.0

    def quantize(self, *zs):
        return np.round(zs[0] / self.step) * self.step

    def constants(self, dim):
        return self.m, self.step * math.sqrt(dim) / 2.0, 0.0


def kw_w(e, mu, m, kappa, b, layout, **kw):
    """A W with ``**kw``: the reference engine calls it; numba's compiler fails on it with an AssertionError."""
    return float(np.sqrt(np.sum(e * e)))
