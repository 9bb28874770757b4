"""Figures of a :class:`~nqcs.results.SimulationResult` (matplotlib, imported lazily).

Each ``plot_*`` function draws on an ``ax`` it is given; :func:`plot_result` assembles
the default figure (tracking error, cumulative transmissions, transmission raster).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["plot_result", "plot_tracking", "plot_raster", "plot_cumulative", "plot_intervals"]

#: Sampling instants of the fastest network shown by :func:`plot_raster`'s default window.
RASTER_SAMPLES = 80
#: Inter-transmission times are rounded to this before binning (they differ by round-off only).
_ROUND = 1e-9


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "png") and not _has_display():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _has_display():
    import os

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def plain(s) -> str:
    """A user-supplied name as literal figure text: matplotlib reads ``$...$`` as mathtext (and fails on ``a$^$``)."""
    return str(s).replace("$", r"\$")


#: Values beyond this magnitude are not drawn: an axis over them overflows (matplotlib's tick locator
#: fails with "arange: cannot compute length" once its limits, margins included, reach inf).
PLOT_MAX = 1e300


def drawable(y):
    """``(y, hidden)``: ``y`` as floats with non-finite values and values beyond :data:`PLOT_MAX` as NaN (a gap
    in the line), and how many were hidden."""
    y = np.array(y, dtype=float)
    bad = ~(np.abs(y) <= PLOT_MAX)
    y[bad] = np.nan
    return y, int(bad.sum())


def note_hidden(ax, hidden):
    """Say on ``ax`` how many values :func:`drawable` hid."""
    if hidden:
        ax.text(0.01, 0.02, f"{hidden} value(s) not finite or beyond {PLOT_MAX:.0e} in magnitude are not drawn",
                transform=ax.transAxes, ha="left", va="bottom", fontsize=7, color="#b00")


def _color(i):
    return _plt().get_cmap("tab10")(i % 10)


def _sampling(result, i):
    return (result.event_network == i) & (result.event_kind == 0)


def plot_tracking(result, ax, outputs=None, style="-", label_suffix="", alpha=1.0):
    """Draw the tracking error components ``eta`` (or a chosen subset) against ``t``."""
    with np.errstate(over="ignore", invalid="ignore"):
        labels, eta = result.eta_labels, result.eta
    for o in outputs or ():
        if isinstance(o, str) and o not in labels:
            raise ValueError(f"plot: output {o!r} unknown; the tracking error's components are {list(labels)}")
    idx = range(len(labels)) if outputs is None else [labels.index(o) if isinstance(o, str) else o for o in outputs]
    hidden = 0
    for k in idx:
        y, h = drawable(eta[:, k])
        hidden += h
        ax.plot(result.t, y, style, lw=0.9, alpha=alpha, label=plain(f"eta.{labels[k]}{label_suffix}"))
    note_hidden(ax, hidden)
    ax.set_xlabel("t")
    ax.set_ylabel("tracking error")
    ax.grid(True, alpha=0.3)


def _raster_window(result, window, shared):
    """``(t0, t1, whole)``: the time window :func:`plot_raster` draws."""
    t_end = float(result.t[-1])
    if isinstance(window, str):
        if window != "all":
            raise ValueError(f"window={window!r}: use None (a short window), 'all', a length or a pair (t0, t1)")
        return 0.0, t_end, True
    if window is None:
        if shared:                        # a window would zoom the axes this one shares its x-axis with
            return 0.0, t_end, True
        counts = [np.flatnonzero(_sampling(result, i)) for i in range(len(result.network_names))]
        fastest = max(counts, key=len) if counts else np.zeros(0, int)
        if fastest.size <= RASTER_SAMPLES:
            return 0.0, t_end, True
        times = result.event_t[fastest]
        # start half an interval before the first shown sample so its tick is not cut by the frame
        t0 = times[-RASTER_SAMPLES] - 0.5 * (times[-RASTER_SAMPLES] - times[-RASTER_SAMPLES - 1])
        return float(t0), t_end, False
    if np.ndim(window) == 0:
        length = float(window)
        if not length > 0:
            raise ValueError(f"window={window!r}: a window length must be positive")
        return max(0.0, t_end - length), t_end, length >= t_end
    t0, t1 = (float(v) for v in window)
    if not t1 > t0:
        raise ValueError(f"window={window!r}: needs t0 < t1")
    return t0, t1, t0 <= 0.0 and t1 >= t_end


def plot_raster(result, ax, *, window=None):
    """One row per (network, node): a bar per transmitted sample, a faint dot per sample not sent.

    Parameters
    ----------
    result : SimulationResult
    ax : matplotlib Axes
    window : None, "all", float or (t0, t1)
        The time window drawn. ``None`` (default): the end of the run holding
        the last ``RASTER_SAMPLES`` (80) sampling instants of the fastest
        network, short enough that every transmission is a separate bar (the
        whole run when it is shorter, or when ``ax`` shares its x-axis with
        other axes, which a window would zoom too); ``"all"``: the whole run; a
        float: the last that many time units; ``(t0, t1)``: that interval.

    The row labels give each node's counts over the *whole* run: transmissions
    / sampling instants at which the protocol chose the node.
    """
    shared = len(ax.get_shared_x_axes().get_siblings(ax)) > 1
    t0, t1, whole = _raster_window(result, window, shared)
    n_win = max((int(np.sum(_sampling(result, i) & (result.event_t >= t0) & (result.event_t <= t1)))
                 for i in range(len(result.network_names))), default=0)
    dense = n_win > 3 * RASTER_SAMPLES            # too many to separate: thin bars, no dots
    ticks, labels = [], []
    r = 0
    for i, net in enumerate(result.network_names):
        samp = _sampling(result, i)
        for k, node in enumerate(result.node_names[i]):
            sel = samp & (result.event_node == k)
            t, tx = result.event_t[sel], result.event_transmitted[sel]
            inw = (t >= t0) & (t <= t1)
            ax.vlines(t[inw & tx], r + 0.15, r + 0.85, color=_color(i), lw=0.5 if dense else 1.6)
            if not dense and np.any(inw & ~tx):
                ax.plot(t[inw & ~tx], np.full(int(np.sum(inw & ~tx)), r + 0.5), ls="none", marker="o", ms=2.2,
                        color=_color(i), alpha=0.35)
            ticks.append(r + 0.5)
            labels.append(plain(f"{net}/{node}: {int(tx.sum())}/{int(sel.sum())}"))
            r += 1
    ax.set_yticks(ticks)
    ax.set_yticklabels(labels, fontsize=7)
    ax.set_ylim(0, max(r, 1))
    ax.invert_yaxis()
    if not shared:
        ax.set_xlim(t0, t1)
    ax.ticklabel_format(axis="x", useOffset=False)
    ax.set_xlabel("t")
    span = "whole run" if whole else f"t in [{t0:.4g}, {t1:.4g}]"
    key = "bar = sent" if dense else "bar = sent, dot = sampled, not sent"
    ax.set_title(f"transmissions per node, {span} ({key}; counts: sent/sampled, whole run)", fontsize=8)


def plot_cumulative(result, ax):
    """Cumulative transmissions per network against ``t`` (solid) and cumulative samples (dashed).

    The dashed line is what a time-triggered network would send; the gap between
    the two is what the trigger saved. The whole horizon is drawn.
    """
    t_end = float(result.t[-1])
    for i, name in enumerate(result.network_names):
        samp = _sampling(result, i)
        ts = result.event_t[samp]
        tt = ts[result.event_transmitted[samp]]
        S, n = ts.size, tt.size
        share = f" ({100.0 * n / S:.0f}% of samples)" if S else ""
        ax.step(np.r_[0.0, tt, t_end], np.r_[0, np.arange(1, n + 1), n], where="post", color=_color(i), lw=1.3,
                label=plain(f"{name}: {n} sent{share}"))
        ax.step(np.r_[0.0, ts, t_end], np.r_[0, np.arange(1, S + 1), S], where="post", color=_color(i), lw=0.9,
                ls="--", alpha=0.6, label=plain(f"{name}: {S} sampled"))
    ax.set_xlim(0.0, t_end)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("t")
    ax.set_ylabel("cumulative count")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    ax.set_title("transmissions (solid) and sampling instants (dashed: the time-triggered count)", fontsize=9)


def _common_period(result, i, d):
    """The sampling period ``T`` if every interval in ``d`` is a whole multiple of one, else ``None``."""
    ts = result.event_t[_sampling(result, i)]
    s = np.round(np.diff(ts), 9)
    if s.size and s.max() - s.min() <= _ROUND * max(1.0, float(s.max())):
        period = float(np.diff(ts).mean())             # constant sampling: intervals are k T
    else:
        period = float(d.min())                        # else a common period, if there is one
    if not period > 0:
        return None
    ratio = d / period
    k = np.rint(ratio)
    return period if np.all(k >= 1) and np.all(np.abs(ratio - k) <= 1e-6 * np.maximum(1.0, k)) else None


def _nice_step(span, most):
    """The smallest of 1, 2, 5, 10, 20, 50, ... giving at most ``most`` ticks over ``span`` integers."""
    scale = 1
    while True:
        for m in (1, 2, 5):
            if span / (m * scale) <= most:
                return m * scale
        scale *= 10


def plot_intervals(result, ax, network):
    """Histogram of the inter-transmission times of ``network`` (name or index).

    When every interval is a whole multiple of a common period (constant
    sampling: ``k T``), one bar per multiple ``k T``, labelled in time units;
    otherwise ordinary bins. Intervals are rounded to 1e-9 first: equal
    intervals differ by round-off only, and the axis never shows an offset.
    """
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    i = result._net(network)
    name = result.network_names[i]
    d = np.round(np.diff(result.transmission_times(i)), 9)
    ax.set_title(plain(f"{name}: inter-transmission times"), fontsize=9)
    ax.set_xlabel("time between transmissions")
    ax.set_ylabel("count")
    if not d.size:
        ax.text(0.5, 0.5, "fewer than two transmissions", ha="center", transform=ax.transAxes)
        return
    period = _common_period(result, i, d)
    if period is not None:
        k = np.rint(d / period).astype(int)
        counts = np.bincount(k)
        ks = np.flatnonzero(counts)
        ax.bar(ks * period, counts[ks], width=0.8 * period, color=_color(i))
        lo, hi = int(ks.min()), int(ks.max())
        step = _nice_step(hi - lo + 1, 8)
        shown = [lo] + [v for v in range(step * math.ceil(lo / step), hi + 1, step) if v - lo >= 0.6 * step]
        ax.set_xticks([v * period for v in shown])
        ax.set_xticklabels([f"{v * period:.4g}\n{v}T" if v != 1 else f"{period:.4g}\nT" for v in shown], fontsize=8)
        ax.set_xlim((lo - 0.7) * period, (max(hi, lo + 3) + 0.7) * period)
        if ks.size == 1:
            ax.text(0.97, 0.92, f"all {d.size} intervals = {lo}T" if lo != 1 else f"all {d.size} intervals = T",
                    ha="right", va="top", transform=ax.transAxes, fontsize=8)
        ax.set_title(plain(f"{name}: inter-transmission times (multiples of T = {period:.4g})"), fontsize=9)
    else:
        ax.hist(d, bins=min(40, max(5, d.size // 20)), color=_color(i))
        ax.xaxis.set_major_formatter(ScalarFormatter(useOffset=False))
        ax.xaxis.set_major_locator(MaxNLocator(6))
        ax.ticklabel_format(axis="x", useOffset=False, style="plain")
    ax.yaxis.set_major_locator(MaxNLocator(nbins=6, integer=True, steps=[1, 2, 5, 10]))
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")


def _sparse_note(result, ax):
    """Say so when only a few points were stored (``store="events"`` or a large ``k``): no curve to trust."""
    if result.t.size <= 3:
        ax.text(0.5, 0.5, f"only {result.t.size} stored points (store={result.meta.get('store', '?')!r}):\n"
                "the trajectory between them was not kept; simulate with store='full' to draw it",
                transform=ax.transAxes, ha="center", va="center", fontsize=8, color="0.3")


def plot_result(result, *, ax=None, title=None, outputs=None):
    """Tracking error, cumulative transmissions (same time axis) and the transmission raster; returns the Figure.

    ``ax``: ``None`` (a new figure), one Axes (the tracking error only, drawn there) or three Axes (the
    three panels).
    """
    plt = _plt()
    if ax is not None and not isinstance(ax, (list, tuple, np.ndarray)):
        plot_tracking(result, ax, outputs)
        _sparse_note(result, ax)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
        if title:
            ax.set_title(title)
        return ax.figure
    n_rows = sum(len(n) for n in result.node_names)
    if ax is None:
        fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(8, 7 + 0.2 * n_rows),
                                         gridspec_kw={"height_ratios": [2, 1.3, 0.4 + 0.25 * n_rows]})
        a2.sharex(a1)
    else:
        axs = list(np.ravel(ax))
        if len(axs) != 3:
            raise ValueError(f"plot: ax must be one Axes or three (tracking, cumulative, raster), got {len(axs)}")
        a1, a2, a3 = axs
        fig = a1.figure
    plot_tracking(result, a1, outputs)
    _sparse_note(result, a1)
    a1.legend(fontsize=7, ncol=4, loc="upper right")
    a1.set_xlabel("")
    plot_cumulative(result, a2)
    plot_raster(result, a3)
    if title:
        a1.set_title(title)
    if ax is None:
        fig.tight_layout()
    return fig
