"""Theorem 1's bounds checked by simulation on the paper's example.

* :func:`check_bounds`: simulate at given ``(T_i, Delta_i)`` with constant and
  with uniformly random intervals and delays (several seeds) and report whether
  the tracking error stays bounded.
* :func:`empirical_masp`: bisection on a common factor ``s`` of the sampling
  bounds, ``T_i = s * T_base_i``, for the largest constant-interval loop that
  still *tracks*: the run succeeds and ``max |eta|`` over the last
  ``window`` time units stays below ``track_tol``. The ratio ``s*`` is the
  empirical MASP over the base (the certified one where it exists): how
  conservative the theorem is here. "Tracks" needs a tolerance because the
  example's tracking error grows smoothly with ``T`` (it is ISS-bounded, never
  zero); the tolerance is part of the answer and is reported with it.

Every function is a pure function of its arguments (picklable, seeded) so that
the runs can be spread over processes.
"""
from __future__ import annotations

import math

import numpy as np

from ..examples import robot_arms as ra
from ..simulate import simulate

__all__ = ["tracking_metric", "run_point", "check_bounds", "empirical_masp", "largest_scale"]


def tracking_metric(res, window: float = 5.0) -> float:
    """``max |eta|`` over the last ``window`` time units (``inf`` if the run diverged)."""
    if not res.success:
        return math.inf
    eta = res.tracking_error_norm()
    return float(eta[res.t >= res.t[-1] - window].max())


def run_point(protocol: str, T, Delta, *, timing: str = "constant", eps_fraction: float = 0.5, seed: int = 0,
              horizon: float = 32.0, rho_fraction: float = 0.5, max_step: float = 1e-3, window: float = 5.0,
              max_norm: float = 1e6, w_reading: str = "example-text") -> dict:
    """One simulation of the example at ``(T, Delta)`` (scalars or per-network pairs); a JSON-ready summary.

    ``w_reading`` picks the example's W (:data:`nqcs.examples.robot_arms.W_READINGS`).
    """
    Ts = tuple(T) if isinstance(T, (tuple, list)) else (T, T)
    Ds = tuple(Delta) if isinstance(Delta, (tuple, list)) else (Delta, Delta)
    Ds = tuple(min(d, t) for d, t in zip(Ds, Ts))
    eps = tuple(eps_fraction * t for t in Ts) if timing == "uniform" else None
    sysm = ra.build(protocol, "event", T=Ts, Delta=Ds, rho_fraction=rho_fraction, timing=timing, eps=eps,
                    w_reading=w_reading)
    res = simulate(sysm, horizon, xp0=ra.XP0, xr0=ra.XR0, seed=seed, max_step=max_step, max_norm=max_norm)
    return {"protocol": sysm.networks[0].protocol.name, "w_reading": w_reading, "T": list(Ts), "Delta": list(Ds),
            "timing": timing, "seed": seed, "horizon": horizon, "status": res.status,
            "warnings": [w["code"] for w in res.meta.get("warnings", [])],
            "max_tracking_error_last_window": tracking_metric(res, window),
            "max_tracking_error": float(np.max(res.tracking_error_norm())),
            "samples": res.samples.tolist(), "transmissions": res.transmissions.tolist()}


def check_bounds(protocol: str, T, Delta, *, seeds=(0, 1, 2), horizon: float = 32.0, rho_fraction: float = 0.5,
                 bound: float = 10.0, mapper=map) -> dict:
    """Simulate at ``(T, Delta)``: constant timing, and uniform timing for each seed.

    ``bounded`` is true when every run succeeds with ``max |eta| <= bound`` over the
    whole horizon. ``mapper`` (e.g. an executor's ``map``) spreads the runs.
    """
    jobs = [("constant", 0)] + [("uniform", s) for s in seeds]
    runs = list(mapper(_run_job, [(protocol, T, Delta, tm, sd, horizon, rho_fraction) for tm, sd in jobs]))
    ok = all(r["status"] == "success" and r["max_tracking_error"] <= bound for r in runs)
    return {"protocol": protocol, "T": T, "Delta": Delta, "bound": bound, "bounded": ok, "runs": runs}


def _run_job(args):
    protocol, T, Delta, timing, seed, horizon, rho_fraction = args
    return run_point(protocol, T, Delta, timing=timing, seed=seed, horizon=horizon, rho_fraction=rho_fraction)


def empirical_masp(protocol: str, T_base, Delta, *, track_tol: float = 1.0, horizon: float = 15.0,
                   window: float = 5.0, s_hi: float = 16.0, rel_tol: float = 0.02, rho_fraction: float = 0.5,
                   max_iter: int = 12, w_reading: str = "example-text") -> dict:
    """Largest common factor ``s`` with ``T_i = s T_base_i`` (constant timing) for which the loop still tracks."""
    Tb = tuple(T_base) if isinstance(T_base, (tuple, list)) else (T_base, T_base)
    points = []

    def tracks(s):
        r = run_point(protocol, tuple(s * t for t in Tb), Delta, horizon=horizon, window=window,
                      rho_fraction=rho_fraction, w_reading=w_reading)
        r["scale"] = s
        r["tracks"] = r["max_tracking_error_last_window"] <= track_tol
        points.append(r)
        return r["tracks"]

    out = {"protocol": protocol, "w_reading": w_reading, "T_base": list(Tb), "Delta": Delta, "track_tol": track_tol,
           "window": window,
           "horizon": horizon, "points": points}
    found = largest_scale(tracks, s_hi=s_hi, rel_tol=rel_tol, max_iter=max_iter, track_tol=track_tol)
    s = found["scale"]
    out.update(scale=s, T=None if s is None else [s * t for t in Tb], reason=found["reason"],
               **({"bracket": found["bracket"]} if "bracket" in found else {}))
    return out


def largest_scale(tracks, *, s_hi: float = 16.0, rel_tol: float = 0.02, max_iter: int = 12,
                  track_tol: float = 1.0) -> dict:
    """The bisection of :func:`empirical_masp` on its own: the largest ``s`` in ``[1, s_hi]`` with ``tracks(s)``.

    ``tracks(s) -> bool`` is called at ``s = 1``, then ``s_hi``, then at geometric midpoints until the
    bracket is within ``rel_tol``. Returns ``{"scale", "reason"}`` (and ``"bracket"`` after a bisection);
    ``scale`` is ``None`` when the loop does not track even at ``s = 1``. Used by ``nqcs sweep``'s
    ``masp`` studies too, so that both apply one criterion.
    """
    if not tracks(1.0):
        return {"scale": None, "reason": f"the loop does not track (max |eta| > {track_tol}) even at T_base"}
    if tracks(s_hi):
        return {"scale": s_hi, "reason": f"still tracks at {s_hi} x T_base (search limit)"}
    lo, hi = 1.0, s_hi
    for _ in range(max_iter):
        if hi / lo - 1.0 <= rel_tol:
            break
        mid = math.sqrt(lo * hi)
        if tracks(mid):
            lo = mid
        else:
            hi = mid
    return {"scale": lo, "reason": None, "bracket": [lo, hi]}
