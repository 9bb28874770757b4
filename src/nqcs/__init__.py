"""nqcs: event-triggered tracking control of networked and quantized control systems.

Table of contents
-----------------
Model (Section III of Ren, Dimarogonas & Jungers)
    :class:`System`, :class:`Node`, :class:`Network`, :class:`NetworkedSystem`
Components
    protocols :class:`RoundRobin`, :class:`TryOnceDiscard`;
    quantizers :class:`UniformQuantizer`, :class:`Zoom`;
    triggers :class:`TimeTriggered`, :class:`PaperETM` (eq 25);
    timing laws :class:`Constant`, :class:`Uniform`, :class:`Trace` (Assumption 2)
Simulation
    :func:`simulate` -> :class:`SimulationResult`; :func:`load`; run diagnostics
    :func:`diagnose` (``result.warnings``)
Studies (many runs, stored in SQLite, resumable)
    :func:`sweep` (``nqcs sweep``), :func:`load_study`; :mod:`nqcs.studies`
Design (Theorem 1)
    :mod:`nqcs.design`
Examples
    :mod:`nqcs.examples.robot_arms` (Section V)
"""
from .errors import STATUS_DIVERGED, STATUS_SUCCESS, CompileNotice, Status
from .networks import Network, NetworkedSystem, Node
from .protocols import Protocol, RoundRobin, TryOnceDiscard
from .quantizers import Quantizer, UniformQuantizer, Zoom
from .results import SimulationResult, load
from .batch import simulate_batch
from .diagnostics import diagnose
from .simulate import FallbackWarning, simulate
from .studies import load_study, sweep
from .systems import LinearMap, System
from .timing import Constant, Trace, TimingLaw, Uniform
from .triggers import NormW, PaperETM, TimeTriggered, TrackingErrorPhi, Trigger, WeightedW, omega_interval

__version__ = "0.1.0"


def __getattr__(name):
    # e_eta and eta (the layout helpers that numba compiles too) import numba: only when asked for
    if name in ("e_eta", "eta"):
        from .compile import layout

        return getattr(layout, name)
    raise AttributeError(f"module 'nqcs' has no attribute {name!r}")


__all__ = [
    "System", "LinearMap", "Node", "Network", "NetworkedSystem",
    "Protocol", "RoundRobin", "TryOnceDiscard",
    "Quantizer", "UniformQuantizer", "Zoom",
    "Trigger", "TimeTriggered", "PaperETM", "NormW", "WeightedW", "omega_interval", "TrackingErrorPhi",
    "TimingLaw", "Constant", "Uniform", "Trace",
    "simulate", "simulate_batch", "FallbackWarning", "SimulationResult", "load", "diagnose",
    "Status", "CompileNotice", "STATUS_SUCCESS", "STATUS_DIVERGED", "__version__", "e_eta", "eta",
]
__all__ += ["sweep", "load_study"]                     # studies (nqcs.studies): nqcs sweep in Python
