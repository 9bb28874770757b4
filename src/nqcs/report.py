"""A self-contained HTML report of a run folder (``nqcs report DIR``).

One file, ``report.html``: figures embedded as PNG data (no network access, no scripts), for
each seed the status and the run diagnostics (:mod:`nqcs.diagnostics`) in a box, the
tracking error per output, the cumulative transmissions against the time-triggered count,
the transmissions per network and node, the histogram of inter-transmission times, the
zoom parameters over time, the counts table, saturations, and the scenario itself.
"""
from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

from .results import load

__all__ = ["write_report", "figures"]


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    from .plotting import _plt

    _plt().close(fig)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def figures(res) -> dict:
    """The report's figures of one result, as base64 PNG strings."""
    from .plotting import _plt, plain, plot_cumulative, plot_intervals, plot_raster

    plt = _plt()
    out = {}
    labels = res.meta["signal_labels"]
    ny = sum(1 for s in labels if s.startswith("yp."))
    fig, ax = plt.subplots(figsize=(9, 3.4))
    for k in range(ny):
        ax.plot(res.t, res.z[:, k] - res.z[:, ny + k], lw=0.9, label=plain(f"{labels[k][3:]}: y_p - y_r"))
    ax.set_xlabel("t")
    ax.set_ylabel("tracking error per output")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    out["tracking"] = _png(fig)

    fig, ax = plt.subplots(figsize=(9, 3))
    plot_cumulative(res, ax)
    fig.tight_layout()
    out["cumulative"] = _png(fig)

    n_rows = sum(len(n) for n in res.node_names)
    fig, ax = plt.subplots(figsize=(9, 0.45 * n_rows + 1.2))
    plot_raster(res, ax)
    fig.tight_layout()
    out["raster"] = _png(fig)

    fig, axes = plt.subplots(1, len(res.network_names), figsize=(4.5 * len(res.network_names), 3), squeeze=False)
    for i, ax in enumerate(axes[0]):
        plot_intervals(res, ax, i)
    fig.tight_layout()
    out["intervals"] = _png(fig)

    fig, ax = plt.subplots(figsize=(9, 3))
    drawn = False
    for k, lab in enumerate(res.meta["mu_labels"]):
        mu = res.mu[:, k]
        ok = mu > 0
        if ok.any():
            ax.semilogy(res.t[ok], mu[ok], lw=0.9, label=plain(lab))
            drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "no quantized node (mu = 0 throughout)", ha="center", transform=ax.transAxes)
    else:
        ax.legend(fontsize=7, ncol=3)
    ax.set_xlabel("t")
    ax.set_ylabel("zoom parameter mu")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    out["mu"] = _png(fig)
    return out


_CSS = """body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}img{max-width:100%;display:block;margin:.5em 0}
pre{background:#f7f7f7;padding:1em;overflow-x:auto;font-size:85%}.bad{color:#b00;font-weight:bold}
.ok{color:#070;font-weight:bold}
.warn{border:2px solid #c80;background:#fff6e0;padding:.5em 1em;margin:.8em 0;border-radius:4px}
.warn h3{margin:.2em 0;color:#8a5a00}.warn li{margin:.3em 0}.warn code{font-weight:bold}"""


def _warnings_box(warnings) -> str:
    """The run diagnostics of one seed in a visible box (a one-line note when there is none)."""
    e = html.escape
    if not warnings:
        return "<p class='ok'>Diagnostics: no warnings.</p>"
    items = "".join(f"<li><code>{e(w['code'])}</code>{' (' + e(w['network']) + ')' if w.get('network') else ''}: "
                    f"{e(w['message'])}</li>" for w in warnings)
    return f"<div class='warn'><h3>{len(warnings)} warning(s)</h3><ul>{items}</ul></div>"


class RunFolderError(ValueError):
    """A folder that is not a (readable) run folder; the message names the file and the problem."""


def _read_summary(run_dir):
    f = run_dir / "summary.json"
    if not f.is_file():
        raise RunFolderError(f"{run_dir}: not a run folder (no summary.json); write one with 'nqcs run'")
    try:
        summary = json.loads(f.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise RunFolderError(f"{f}: damaged ({err})") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("runs"), list) or "scenario" not in summary:
        raise RunFolderError(f"{f}: damaged (expected an object with 'scenario' and a list 'runs')")
    for k, run in enumerate(summary["runs"]):
        need = ("seed", "file", "status", "message", "final_tracking_error", "max_tracking_error")
        if not isinstance(run, dict) or any(key not in run for key in need):
            raise RunFolderError(f"{f}: runs[{k}] is damaged (needs {list(need)})")
    return summary


def write_report(run_dir) -> Path:
    """Write ``run_dir/report.html`` from the folder written by :func:`nqcs.scenario.run_scenario`.

    A folder whose run was interrupted gets a report of the seeds that finished, marked as such;
    a damaged folder raises :class:`RunFolderError` naming the file.
    """
    from .fileio import write_text
    from .results import ResultFileError

    run_dir = Path(run_dir)
    summary = _read_summary(run_dir)
    try:
        meta = json.loads((run_dir / "meta.json").read_text()) if (run_dir / "meta.json").is_file() else {}
    except json.JSONDecodeError as err:
        raise RunFolderError(f"{run_dir / 'meta.json'}: damaged ({err})") from None
    scenario = (run_dir / "scenario.toml").read_text() if (run_dir / "scenario.toml").is_file() else ""
    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>nqcs: {e(summary['scenario'])}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>nqcs run: {e(summary['scenario'])}</h1>",
             f"<p>nqcs {e(str(meta.get('versions', {}).get('nqcs', '?')))}, engine(s) "
             f"{e(', '.join(meta.get('engines', [])))}, seeds {e(str(meta.get('seeds', [])))}.</p>"]
    if not summary.get("complete", True):
        parts.append(f"<div class='warn'><h3>incomplete run ({e(str(summary.get('state')))})</h3><p>only the seeds "
                     f"{e(str(summary.get('seeds_done', [])))} of {e(str(meta.get('seeds', '?')))} finished; this "
                     "report shows those.</p></div>")
    for run in summary["runs"]:
        f = (run_dir / str(run["file"])).resolve()
        if run_dir.resolve() not in f.parents:
            raise RunFolderError(f"{run_dir / 'summary.json'}: seed {run['seed']}: file {run['file']!r} lies outside "
                                 "the run folder")
        try:
            res = load(f)
        except (ResultFileError, OSError) as err:
            raise RunFolderError(f"{run_dir}: seed {run['seed']}: {err}") from None
        figs = figures(res)
        cls = "ok" if run["status"] == "success" else "bad"
        eta = res.tracking_error_norm()
        late = res.t >= 0.1 * float(res.t[-1])
        late_max = float(eta[late].max()) if late.any() else float("nan")
        parts.append(f"<h2>seed {run['seed']}</h2><p>status: <span class='{cls}'>{e(run['status'])}</span> "
                     f"({e(run['message'])}); tracking error: initial {float(eta[0]):.4g}, final "
                     f"{run['final_tracking_error']:.4g}, largest {run['max_tracking_error']:.4g} (largest after "
                     f"t = {0.1 * float(res.t[-1]):.4g}: {late_max:.4g}).</p>")
        info = res.meta.get("engine_info") or {}
        if info:
            how = (f"compiled engine{'; its kernel compiled in this run' if info.get('kernel_compiled_now') else ''}"
                   if info.get("engine") == "fast" else
                   f"reference engine{'; the compiled one could not run it: ' + info['fallback_reason'] if info.get('fallback_reason') else ''}")
            parts.append(f"<p>engine: {e(how)}; compile time {info.get('compile_s', 0):.3g} s.</p>")
        parts.append(_warnings_box(res.warnings if "warnings" in res.meta else run.get("warnings", [])))
        parts.append("<table><tr><th>network</th><th>node</th><th>chosen at samplings</th><th>transmissions</th>"
                     "<th>saturations</th></tr>")
        for i, name in enumerate(res.network_names):
            for k, node in enumerate(res.node_names[i]):
                parts.append(f"<tr><td>{e(name)}</td><td>{e(node)}</td><td>{int(res.node_samples(i)[k])}</td>"
                             f"<td>{int(res.node_transmissions(i)[k])}</td><td>{int(res.saturations(i)[k])}</td></tr>")
            parts.append(f"<tr><th>{e(name)}</th><th>all</th><th>{int(res.samples[i])}</th>"
                         f"<th>{int(res.transmissions[i])}</th><th>{int(res.saturations(i).sum())}</th></tr>")
        parts.append("</table>")
        under = [f"{n}: t = {u:.4g}" for n, u in zip(res.network_names, res.meta["mu_underflow"]) if u is not None]
        if under:
            parts.append(f"<p>mu underflowed to 0 (the paper's zoom rule): {e('; '.join(under))}.</p>")
        for key, title in (("tracking", "Tracking error per output"), ("cumulative", "Cumulative transmissions"),
                           ("raster", "Transmissions per network and node"), ("intervals", "Inter-transmission times"),
                           ("mu", "Zoom parameters")):
            parts.append(f"<h3>{title}</h3><img alt='{e(title)}' src='data:image/png;base64,{figs[key]}'>")
    parts.append(f"<h2>Scenario</h2><pre>{e(scenario)}</pre></body></html>")
    return write_text(run_dir / "report.html", "\n".join(parts))
