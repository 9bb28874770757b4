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

import numpy as np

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
    from .plotting import _plt, drawable, note_hidden, plain, plot_cumulative, plot_intervals, plot_raster

    plt = _plt()
    out = {}
    labels = res.meta["signal_labels"]
    ny = sum(1 for s in labels if s.startswith("yp."))
    fig, ax = plt.subplots(figsize=(9, 3.4))
    hidden = 0
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(ny):
            y, h = drawable(res.z[:, k] - res.z[:, ny + k])
            hidden += h
            ax.plot(res.t, y, lw=0.9, label=plain(f"{labels[k][3:]}: y_p - y_r"))
    note_hidden(ax, hidden)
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
        ok = (mu > 0) & (mu <= 1e300)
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


def _read_text(f: Path, what: str) -> str:
    """A file of the run folder as UTF-8 text; a folder, unreadable bytes or another encoding are named errors."""
    if f.is_dir():
        raise RunFolderError(f"{f}: is a folder, not the run's {what}")
    try:
        return f.read_bytes().decode("utf-8")
    except UnicodeDecodeError as err:
        raise RunFolderError(f"{f}: damaged (not UTF-8 text: byte {err.start} is "
                             f"{f.read_bytes()[err.start:err.start + 1]!r})") from None
    except OSError as err:
        raise RunFolderError(f"{f}: cannot read it ({err.strerror})") from None


def _read_json(f: Path, what: str):
    try:
        return json.loads(_read_text(f, what))
    except json.JSONDecodeError as err:
        raise RunFolderError(f"{f}: damaged ({err})") from None


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_fields(f, where, doc, rules):
    """``rules``: key -> (test, what it must be, required); a wrong field is named with its value."""
    for key, (ok, must, required) in rules.items():
        if key not in doc:
            if required:
                raise RunFolderError(f"{f}: {where}{key} is missing")
            continue
        if not ok(doc[key]):
            shown = repr(doc[key])
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            raise RunFolderError(f"{f}: {where}{key} = {shown}: must be {must}")


_STR = (lambda v: isinstance(v, str), "a string")
_NUM_OR_NULL = (lambda v: v is None or _is_number(v), "a number or null")
_LIST = (lambda v: isinstance(v, list), "a list")
_WARNINGS = (lambda v: isinstance(v, list) and all(isinstance(w, dict) and isinstance(w.get("code"), str)
                                                    and isinstance(w.get("message", ""), str)
                                                    and isinstance(w.get("network") or "", str) for w in v),
             "a list of {code, network, message} objects")
_SUMMARY = {"scenario": (*_STR, True), "runs": (*_LIST, True), "complete": (lambda v: isinstance(v, bool), "true or "
                                                                          "false", False),
            "state": (*_STR, False), "seeds_done": (*_LIST, False), "error": (*_STR, False)}
_RUN = {"seed": (lambda v: isinstance(v, int) and not isinstance(v, bool), "a whole number", True),
        "file": (*_STR, True), "status": (*_STR, True), "message": (*_STR, True),
        "final_tracking_error": (*_NUM_OR_NULL, True), "max_tracking_error": (*_NUM_OR_NULL, True),
        "warnings": (*_WARNINGS, False)}
_META = {"versions": (lambda v: isinstance(v, dict), "an object", False),
         "engines": (lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v), "a list of names", False),
         "seeds": (*_LIST, False), "state": (*_STR, False)}


def _read_summary(run_dir):
    f = run_dir / "summary.json"
    if not f.exists():
        raise RunFolderError(f"{run_dir}: not a run folder (no summary.json); write one with 'nqcs run'")
    summary = _read_json(f, "summary.json")
    if not isinstance(summary, dict):
        raise RunFolderError(f"{f}: damaged (expected an object with 'scenario' and a list 'runs', got "
                             f"{type(summary).__name__})")
    _check_fields(f, "", summary, _SUMMARY)
    for k, run in enumerate(summary["runs"]):
        if not isinstance(run, dict):
            raise RunFolderError(f"{f}: runs[{k}] is damaged (must be an object, got {type(run).__name__})")
        _check_fields(f, f"runs[{k}].", run, _RUN)
    return summary


def _read_meta(run_dir) -> dict:
    f = run_dir / "meta.json"
    if not f.exists():
        return {}
    meta = _read_json(f, "meta.json")
    if not isinstance(meta, dict):
        raise RunFolderError(f"{f}: damaged (must be a JSON object, got {type(meta).__name__})")
    _check_fields(f, "", meta, _META)
    return meta


def _num(v) -> str:
    """A number of summary.json for the report (``null``: a NaN or infinite value, written as such by JSON)."""
    return "not finite (null in summary.json)" if v is None else f"{v:.4g}"


def write_report(run_dir) -> Path:
    """Write ``run_dir/report.html`` from the folder written by :func:`nqcs.scenario.run_scenario`.

    A folder whose run was interrupted or failed gets a report of the seeds that finished, marked
    as such; a damaged folder (a file that is not what the run wrote, a field of the wrong type)
    raises :class:`RunFolderError` naming the file and the field.
    """
    from .fileio import write_text
    from .results import ResultFileError

    run_dir = Path(run_dir)
    summary = _read_summary(run_dir)
    meta = _read_meta(run_dir)
    f_scn = run_dir / "scenario.toml"
    scenario = _read_text(f_scn, "scenario.toml") if f_scn.exists() else ""
    target = run_dir / "report.html"
    if target.is_dir():
        raise RunFolderError(f"{target}: is a folder where the report is written; remove it")
    e = html.escape
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>nqcs: {e(summary['scenario'])}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>nqcs run: {e(summary['scenario'])}</h1>",
             f"<p>nqcs {e(str(meta.get('versions', {}).get('nqcs', '?')))}, engine(s) "
             f"{e(', '.join(meta.get('engines', [])))}, seeds {e(str(meta.get('seeds', [])))}.</p>"]
    if not summary.get("complete", True):
        why = f" The run stopped on: {e(summary['error'])}" if summary.get("error") else ""
        parts.append(f"<div class='warn'><h3>incomplete run ({e(str(summary.get('state')))})</h3><p>only the seeds "
                     f"{e(str(summary.get('seeds_done', [])))} of {e(str(meta.get('seeds', '?')))} finished; this "
                     f"report shows those.{why}</p></div>")
    for run in summary["runs"]:
        f = (run_dir / str(run["file"])).resolve()
        if run_dir.resolve() not in f.parents:
            raise RunFolderError(f"{run_dir / 'summary.json'}: seed {run['seed']}: file {run['file']!r} lies outside "
                                 "the run folder")
        try:
            res = load(f)
        except (ResultFileError, OSError) as err:
            raise RunFolderError(f"{run_dir}: seed {run['seed']}: {err}") from None
        try:
            figs = figures(res)
        except Exception as err:  # noqa: BLE001 - a figure that cannot be drawn is said, not the end of the report
            figs = {"error": f"{type(err).__name__}: {err}"}
        cls = "ok" if run["status"] == "success" else "bad"
        with np.errstate(over="ignore", invalid="ignore"):
            eta = res.tracking_error_norm()
        late = res.t >= 0.1 * float(res.t[-1])
        late_max = float(eta[late].max()) if late.any() else float("nan")
        parts.append(f"<h2>seed {run['seed']}</h2><p>status: <span class='{cls}'>{e(run['status'])}</span> "
                     f"({e(run['message'])}); tracking error: initial {float(eta[0]):.4g}, final "
                     f"{_num(run['final_tracking_error'])}, largest {_num(run['max_tracking_error'])} (largest after "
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
        if "error" in figs:
            parts.append(f"<p class='bad'>The figures of this seed could not be drawn: {e(figs['error'])}</p>")
            continue
        for key, title in (("tracking", "Tracking error per output"), ("cumulative", "Cumulative transmissions"),
                           ("raster", "Transmissions per network and node"), ("intervals", "Inter-transmission times"),
                           ("mu", "Zoom parameters")):
            parts.append(f"<h3>{title}</h3><img alt='{e(title)}' src='data:image/png;base64,{figs[key]}'>")
    parts.append(f"<h2>Scenario</h2><pre>{e(scenario)}</pre></body></html>")
    try:
        return write_text(target, "\n".join(parts))
    except OSError as err:
        raise RunFolderError(f"{target}: cannot write it ({err.strerror or err})") from None
