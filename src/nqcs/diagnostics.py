"""Run diagnostics: what a plain ``status == "success"`` does not say.

:func:`diagnose` reads a result's event log and stored points together with the
model that produced them and returns a list of warnings, each a plain dict
``{"code": str, "network": str | None, "message": str}`` (JSON-ready). The front
door (:func:`nqcs.simulate`) stores them in ``result.meta["warnings"]``, read back
as :attr:`nqcs.SimulationResult.warnings`.

Codes (:data:`WARNING_CODES`)
-----------------------------
``etm-inert``
    A network whose trigger is a :class:`~nqcs.PaperETM` with ``rho > 0``
    transmitted at every sampling instant: the ETM saved nothing. The message
    says why when the model tells: ``phi_i`` identically 0 (no plant/reference
    output pair on the network), ``lambda_bar = 0``, ``W_i`` containing
    ``|mu_i|`` while some quantized node keeps its ``mu`` away from 0
    (``Omega = 1`` or a floor ``mu_min > 0``), or else the threshold ratio
    ``rho lambda_bar / gamma`` that ``W_i^2 / phi_i`` never fell below (eq 25).
``no-transmissions``
    A network that sampled but never transmitted.
``saturations``
    A network whose quantizers saturated (``|z| > m mu``, Assumption 4 violated)
    at least once; counts per node and the first time.
``tracking-lost``
    Only for a successful run: the largest tracking error (``|x_p - x_r|``, or ``|y_p - y_r|``
    where the reference's state dimension differs)
    over the last tenth of the horizon exceeds ``|eta(0, 0)|``, and also
    10 % of the largest ``|x_r|`` (so that a run starting on the reference,
    ``|eta(0, 0)| = 0``, is not flagged for the bounded error that quantization and
    sampling always leave) and 1e-9.
    Computed from the *stored* points: with ``store="events"`` only the first
    and the last point are stored, fewer than two lie in the last tenth, and
    this check says nothing.

To add a code: a function ``_check_<name>(ctx) -> list[dict]`` appended to
``_CHECKS`` and its code to :data:`WARNING_CODES`.
"""
from __future__ import annotations

import math

import numpy as np

from .triggers import NormW, PaperETM, TrackingErrorPhi, WeightedW
from .results import log_counts

__all__ = ["diagnose", "WARNING_CODES"]

#: Every code :func:`diagnose` can emit.
WARNING_CODES = ("etm-inert", "no-transmissions", "saturations", "tracking-lost")

#: ``|eta|`` values at or below this are round-off, never "lost tracking".
ETA_FLOOR = 1e-9
#: The tracking check looks at ``t >= (1 - LATE_FRACTION) * t_final``.
LATE_FRACTION = 0.1
#: ... and needs the late error above this fraction of the largest ``|x_r|`` too.
REF_FRACTION = 0.1


def _warning(code, network, message):
    return {"code": code, "network": network, "message": message}


def diagnose(system, result, counts=None) -> list[dict]:
    """Warnings about a run that a plain ``success`` hides (see the module docstring for the codes).

    Parameters
    ----------
    system : NetworkedSystem or compiled Model
        The model ``result`` was simulated from (its triggers, layouts and zooms
        explain what the event log shows).
    result : SimulationResult
    counts : array of shape (N, 3), optional
        Per network: samples, transmissions and saturations, as :func:`nqcs.results.log_counts`
        takes them from the event log (the default); ``simulate`` passes the engine's own counts.

    Returns
    -------
    list of dict
        ``{"code", "network", "message"}`` per warning; ``network`` is ``None``
        for a warning about the whole loop. Empty when nothing is wrong.
    """
    sysm = getattr(system, "system", system)      # a compiled Model carries its NetworkedSystem
    ctx = _Context(sysm, result, counts)
    out = []
    for check in _CHECKS:
        out.extend(check(ctx))
    return out


class _Context:
    """What every check reads, computed once."""

    def __init__(self, sysm, res, counts=None):
        self.sysm = sysm
        self.res = res
        self.names = [n.name for n in sysm.networks]
        if len(res.network_names) != len(self.names) or list(res.network_names) != self.names:
            raise ValueError(f"diagnose: the result's networks {res.network_names} are not the system's {self.names}")
        n = len(self.names)
        if counts is None:
            counts = log_counts(res.event_network, res.event_kind, res.event_transmitted, res.event_saturated, n)
        self.samples, self.transmissions, self.saturated = counts[:, 0], counts[:, 1], counts[:, 2]
        self._k0 = None
        self.tracks = res.t.size > 0
        self.t_final = float(res.meta.get("t_final", res.t[-1] if res.t.size else 0.0))
        self._eta_norm = None

    @property
    def eta_norm(self):
        """``|x_p - x_r|`` (or ``|y_p - y_r|``) at the stored points, taken where a check needs it."""
        if self._eta_norm is None and self.tracks:
            self._eta_norm = self.res.tracking_error_norm()
        return self._eta_norm

    def sampling(self, i):
        """The log's sampling instants of network ``i`` (a mask), where a check needs them."""
        if self._k0 is None:
            self._k0 = self.res.event_kind == 0
        return (self.res.event_network == i) & self._k0


def _check_etm_inert(ctx):
    out = []
    for i, (net, lay) in enumerate(zip(ctx.sysm.networks, ctx.sysm.layouts)):
        trig = net.trigger
        S = int(ctx.samples[i])
        if not (isinstance(trig, PaperETM) and trig.rho > 0 and S > 0 and int(ctx.transmissions[i]) == S):
            continue
        head = (f"network '{net.name}': the event-triggered mechanism (rho = {trig.rho:.4g} > 0) transmitted at "
                f"every one of its {S} sampling instants, so it saved nothing over a time-triggered network. ")
        out.append(_warning("etm-inert", net.name, head + _inert_reason(ctx, i, net, lay, trig)))
    return out


def _mu_floor(net):
    """The largest lower bound of ``|mu_i|`` the zooms guarantee, and the nodes that keep it up."""
    floors, who = [], []
    for nd in net.nodes:
        if nd.quantizer is None:
            continue                      # no quantizer, no zoom: mu = 0 throughout
        z = nd.zoom
        if z.omega == 1.0:                # eq (8) with Omega = 1: mu never shrinks (a zoom-out only raises it)
            floors.append(z.mu0)
            who.append(f"node '{nd.name}': Omega = 1, mu0 = {z.mu0:.4g}")
        elif z.mu_min > 0:
            floors.append(z.mu_min)
            who.append(f"node '{nd.name}': floor mu_min = {z.mu_min:.4g}")
    return math.sqrt(sum(f * f for f in floors)), who


def _inert_reason(ctx, i, net, lay, trig):
    g = ctx.res.event_gamma[ctx.sampling(i)]
    g_min = float(np.nanmin(g)) if g.size and not np.all(np.isnan(g)) else math.nan
    rl = trig.rho * trig.lambda_bar
    # (a) eq (33): phi_i = |eta_i|^2 over the output pairs (yp[k], yr[k]) carried by network i
    if isinstance(trig.phi, TrackingErrorPhi) and lay.pair_p.size == 0:
        return ("phi_i = |eta_i|^2 is identically 0 because the network carries no pair of plant and reference "
                "outputs (yp[k] together with yr[k]), so Gamma_i = gamma W_i^2 >= 0 at every sample (eq 25): it is "
                "time-triggered in effect. Carry each yp[k] with its yr[k] on this network, or declare it "
                "time-triggered.")
    if rl == 0:
        return ("lambda_bar = 0 removes the threshold term rho lambda_bar phi_i, so Gamma_i = gamma W_i^2 >= 0 at "
                "every sample (eq 25): it is time-triggered in effect.")
    w_has_mu = isinstance(trig.W, WeightedW) or (isinstance(trig.W, NormW) and "mu" in trig.W.channels)
    floor, who = _mu_floor(net)
    if w_has_mu and floor > 0:
        level = trig.gamma * floor * floor
        return (f"W_i contains |mu_i| and mu never shrinks below {floor:.4g} ({'; '.join(who)}), so "
                f"gamma W_i^2 >= {level:.4g} and a sample can be skipped only where rho lambda_bar phi_i exceeds "
                f"that, which needs |eta_i| > {math.sqrt(level / rl):.4g}; no sample did (smallest Gamma_i = "
                f"{g_min:.4g}). Let mu shrink (Omega < 1, mu_min = 0) or leave mu out of W_i.")
    ratio = rl / trig.gamma
    return (f"A sample is skipped only when W_i^2 < (rho lambda_bar / gamma) phi_i = {ratio:.4g} phi_i (eq 25); "
            f"W_i^2 never fell below that fraction of phi_i (smallest Gamma_i = {g_min:.4g}). A larger rho (below "
            "rho_bar of eq 27) or a smaller gamma raises the fraction.")


def _check_no_transmissions(ctx):
    out = []
    for i, name in enumerate(ctx.names):
        S = int(ctx.samples[i])
        if S == 0 or int(ctx.transmissions[i]) != 0:
            continue
        msg = (f"network '{name}': none of its {S} sampling instants was transmitted; its receivers held their "
               "initial values for the whole run.")
        if ctx.tracks and ctx.eta_norm.size >= 2:
            e0, e1 = float(ctx.eta_norm[0]), float(ctx.eta_norm[-1])
            if e1 > e0 and e1 > ETA_FLOOR:
                msg += (f" The tracking error grew from |eta(0, 0)| = {e0:.4g} to {e1:.4g} at "
                        f"t = {float(ctx.res.t[-1]):.4g}.")
        out.append(_warning("no-transmissions", name, msg))
    return out


def _check_saturations(ctx):
    out = []
    res = ctx.res
    for i, name in enumerate(ctx.names):
        if ctx.saturated[i] == 0:
            continue
        sel = ctx.sampling(i) & res.event_saturated
        total = int(sel.sum())
        if total == 0:
            continue
        counts = res.saturations(i)
        nodes = res.node_names[i]
        per = ", ".join(f"'{nodes[k]}' {int(c)}" for k, c in enumerate(counts) if c > 0)
        t0 = float(res.event_t[sel][0])
        sent = int((sel & res.event_transmitted).sum())
        out.append(_warning("saturations", name, (
            f"network '{name}': a quantizer saturated (|z| > m mu, Assumption 4 violated) at {total} of "
            f"{int(ctx.samples[i])} sampling instants ({sent} of them transmitted), first at t = {t0:.4g}; per "
            f"node: {per}. The quantization error bound does not hold at those samples: enlarge the range m or "
            "mu0, or add a zoom-out.")))
    return out


def _check_tracking_lost(ctx):
    res = ctx.res
    if not (ctx.tracks and res.success):
        return []
    t_late = (1.0 - LATE_FRACTION) * ctx.t_final
    late = res.t >= t_late
    if np.count_nonzero(late) < 2:               # e.g. store="events": the last tenth is not stored
        return []
    e0 = float(ctx.eta_norm[0])
    e_late = float(ctx.eta_norm[late].max())
    by_state = res.x_p.shape[1] == res.x_r.shape[1]
    ref = res.x_r if by_state else res.z[:, len(res.eta_labels):2 * len(res.eta_labels)]
    scale = REF_FRACTION * float(np.max(np.linalg.norm(ref, axis=1)))
    err, rname = ("|x_p - x_r|", "|x_r|") if by_state else ("|y_p - y_r|", "|y_r|")
    if e_late > max(e0, scale, ETA_FLOOR):
        return [_warning("tracking-lost", None, (
            f"the tracking error {err} did not decay: its largest value over the last tenth of the horizon "
            f"(t >= {t_late:.4g}) is {e_late:.4g}, above its initial value |eta(0, 0)| = {e0:.4g}"
            + (f" and above {REF_FRACTION:.0%} of the largest {rname} ({scale:.4g})." if scale > e0 else ".")))]
    return []


_CHECKS = (_check_etm_inert, _check_no_transmissions, _check_saturations, _check_tracking_lost)
