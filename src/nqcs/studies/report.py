"""``<store>.html``: one self-contained page of a study store (``nqcs report runs.sqlite`` writes ``runs.html``).

Figures embedded as PNG data (no network access, no scripts), in the style of a run's
``report.html`` (:mod:`nqcs.report`): the statuses and warnings of every run; for each axis
the transmissions per network and the tracking errors against it (mean over the other axes
and the replicates, the band from the smallest to the largest); a heat map for each pair of
axes; for a study without axes (Monte Carlo) histograms of the spread; for a ``masp`` study
the empirical MASP-MAD curve beside Theorem 1's certified one on the same axes; the runs
that failed with their messages; the study file itself.
"""
from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np

__all__ = ["write_study_report", "figures"]

_MAX_PAIRS = 3


def _numeric(s):
    import pandas as pd

    return pd.api.types.is_numeric_dtype(s) and not pd.api.types.is_bool_dtype(s)


def _axes(df, studies):
    """The axis columns of the store's latest study file that the rows have (grid and zip, then random)."""
    if not studies:
        return [], []
    ax = json.loads(studies[-1]["axes"])
    grid = [c for c in ax.get("grid", []) + [p for z in ax.get("zip", []) for p in z] if c in df.columns]
    rnd = [c for c in df.columns if any(c == p or c.startswith(p + "[") for p in ax.get("random", []))]
    return grid, rnd


def _networks(df):
    return [c[len("transmissions["):-1] for c in df.columns
            if c.startswith("transmissions[") and "." not in c[len("transmissions["):-1]]


def _text(v) -> str:
    """A stored text that may be NULL (None, or NaN once pandas has read it) as a string ("" for NULL)."""
    if v is None or (isinstance(v, float) and v != v):
        return ""
    try:
        import pandas as pd

        if v is pd.NA:
            return ""
    except ImportError:  # pragma: no cover
        pass
    return str(v)


#: Units of the fields an axis may set: the label of a figure's axis says what the number is.
_UNITS = {"interval_max": "T_i, s", "interval": "T_i, s", "interval_min": "eps_i, s", "delay_max": "Delta_i, s",
          "delay": "Delta_i, s", "horizon": "s", "max_step": "s", "tau0": "s"}


def _label(col: str) -> str:
    """``networks[*].timing.interval_max (T_i, s)``: the path, and what it is where nqcs knows its unit."""
    last = col.split(".")[-1].split("[")[0]
    unit = _UNITS.get(last)
    return f"{col} ({unit})" if unit else col


def _x(df, col):
    """Positions and tick labels of an axis (numbers as they are; anything else in order of appearance)."""
    if _numeric(df[col]):
        return df[col].astype(float), None
    cats = list(dict.fromkeys(df[col].astype(str)))
    return df[col].astype(str).map({c: k for k, c in enumerate(cats)}).astype(float), cats


def _band(ax, df, xcol, ycol, label, offset=0.0):
    x, cats = _x(df, xcol)
    d = df.assign(_x=x, _y=df[ycol].astype(float)).dropna(subset=["_y"])
    if d.empty:
        return False
    g = d.groupby("_x")["_y"]
    m, lo, hi = g.mean(), g.min(), g.max()
    if cats:                    # categories: points with the range as error bars (no line: no order between them)
        ax.errorbar(m.index + offset, m.values, yerr=[(m - lo).values, (hi - m).values], fmt="o", ms=4, capsize=3,
                    label=label)
        ax.set_xticks(range(len(cats)), cats, rotation=20, fontsize=7)
        ax.set_xlim(-0.5, len(cats) - 0.5)
        return True
    line, = ax.plot(m.index, m.values, "-o", ms=3, label=label)
    if (hi > lo).any():
        ax.fill_between(m.index, lo.values, hi.values, alpha=0.2, color=line.get_color())
    return True


def figures(df, studies) -> list[tuple[str, str, str]]:
    """``(title, alt, base64 png)`` for every figure of the report."""
    from ..plotting import _plt
    from ..report import _png

    plt = _plt()
    out = []
    ok = df[df["status"] == "success"]
    nets = _networks(df)
    kind = studies[-1]["kind"] if studies else "runs"
    grid, rnd = _axes(df, studies)
    if kind == "masp":
        out.append(_masp_figure(plt, _png, df, studies))
    elif ok.empty:
        return out
    else:
        for col in grid:
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6))
            cat = not _numeric(ok[col])            # categories: the series side by side, not on top of each other
            for k, n in enumerate(nets):
                _band(a1, ok, col, f"transmissions[{n}]", n, offset=(k - (len(nets) - 1) / 2) * 0.12 * cat)
            a1.set_ylabel("transmissions per network")
            errors = (("max_tracking_error", "max |eta|"), ("final_tracking_error", "final |eta|"))
            for k, (c, lab) in enumerate(errors):
                _band(a2, ok, col, c, lab, offset=(k - 0.5) * 0.12 * cat)
            a2.set_ylabel("tracking error")
            if _numeric(ok[col]) and (ok["max_tracking_error"].astype(float) > 0).all():
                a2.set_yscale("log")
            for a in (a1, a2):
                a.set_xlabel(_label(col))
                a.grid(True, alpha=0.3)
                a.legend(fontsize=7)
            fig.tight_layout()
            title = f"Transmissions and tracking error against {col}"
            out.append((title, title, _png(fig)))
        pairs = [(a, b) for i, a in enumerate(grid) for b in grid[i + 1:]][:_MAX_PAIRS]
        for a, b in pairs:
            fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
            for axh, (c, lab) in zip(axs, (("transmissions", "mean transmissions (all networks)"),
                                           ("max_tracking_error", "mean max |eta|"))):
                piv = ok.pivot_table(index=b, columns=a, values=c, aggfunc="mean")
                im = axh.imshow(piv.values.astype(float), origin="lower", aspect="auto", cmap="viridis")
                axh.set_xticks(range(piv.shape[1]), [f"{v:.4g}" if isinstance(v, float) else str(v)
                                                     for v in piv.columns], rotation=30, fontsize=7)
                axh.set_yticks(range(piv.shape[0]), [f"{v:.4g}" if isinstance(v, float) else str(v)
                                                     for v in piv.index], fontsize=7)
                axh.set_xlabel(_label(a))
                axh.set_ylabel(_label(b))
                axh.set_title(lab, fontsize=9)
                fig.colorbar(im, ax=axh)
            fig.tight_layout()
            title = f"Heat maps over {a} and {b}"
            out.append((title, title, _png(fig)))
        if not grid:
            fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.4))
            for n in nets:
                a1.hist(ok[f"transmissions[{n}]"].astype(float), bins=30, alpha=0.6, label=n)
            a1.set_xlabel("transmissions")
            a1.set_ylabel("runs")
            a1.legend(fontsize=7)
            a2.hist(ok["max_tracking_error"].astype(float), bins=30, alpha=0.8)
            a2.set_xlabel("max |eta|")
            a2.set_ylabel("runs")
            fig.tight_layout()
            title = f"Spread over {len(ok)} runs"
            out.append((title, title, _png(fig)))
        # the random components that vary (a component of a vector draw with std 0 is a constant: no figure)
        for col in [c for c in rnd if _numeric(ok[c]) and ok[c].astype(float).nunique() > 1][:4]:
            fig, ax = plt.subplots(figsize=(6, 3.2))
            ax.plot(ok[col].astype(float), ok["max_tracking_error"].astype(float), ".", ms=3)
            ax.set_xlabel(_label(col))
            ax.set_ylabel("max |eta|")
            ax.grid(True, alpha=0.3)
            fig.tight_layout()
            title = f"Max tracking error against the random {col}"
            out.append((title, title, _png(fig)))
    return out


def _masp_figure(plt, png, df, studies):
    from .masp import certified_curves

    base = json.loads(studies[-1]["base"])
    cert = certified_curves(base)
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    drawn = False
    for c in df.columns:
        if not c.startswith("masp_T["):
            continue
        n = c[len("masp_T["):-1]
        d = df[["masp_Delta[" + n + "]", c]].astype(float).dropna().groupby("masp_Delta[" + n + "]")[c]
        m = d.mean()
        if m.empty:
            continue
        line, = ax.plot(m.index, m.values, "-o", ms=4, label=f"{n}: empirical (bisection, still tracks)")
        drawn = True
        if n in cert["curves"]:
            cv = cert["curves"][n]
            ax.plot(cv["Delta"], cv["T"], "--", color=line.get_color(), label=f"{n}: certified (Theorem 1)")
    if not drawn:
        ax.text(0.5, 0.5, "no network tracked at its base T_i", ha="center", transform=ax.transAxes)
    ax.set_xlabel("MAD Delta_i (s)")
    ax.set_ylabel("largest T_i (MASP, s)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    if drawn:
        ax.legend(fontsize=7)
    if cert["reason"]:
        ax.set_title("certified: " + (cert["reason"][:90] + "..." if len(cert["reason"]) > 90 else cert["reason"]),
                     fontsize=7)
    fig.tight_layout()
    title = "Empirical MASP-MAD curve beside the certified one"
    return title, title, png(fig)


def default_report_path(store) -> Path:
    """Where a store's report goes by default: ``<stem>.html`` for a ``.sqlite`` store, ``<name>.html`` for any
    other name (``runs.db`` -> ``runs.db.html``), so that stores of one stem in one folder never share a page."""
    store = Path(store)
    return store.with_name(store.stem + ".html") if store.suffix == ".sqlite" else store.with_name(store.name + ".html")


def _is_sqlite(path: Path) -> bool:
    if not Path(path).is_file():
        return False
    try:
        with open(path, "rb") as fh:
            return fh.read(16) == b"SQLite format 3\x00"
    except OSError:
        return False


def _report_owner(page: Path):
    """The store an existing report page names (its ``nqcs-store`` meta tag); ``""`` for a study page of an
    earlier nqcs that named none; ``None`` for anything else (or no file)."""
    if not Path(page).is_file():             # missing, a folder, a pipe (never opened: it would block)
        return None
    try:
        with open(page, encoding="utf-8", errors="replace") as fh:
            head = fh.read(4096)
    except OSError:
        return None
    if not head.startswith("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"):
        return None
    m = re.search(r"<meta name='nqcs-store' content='([^']*)'>", head)
    if m:
        return html.unescape(m.group(1))
    # a page of an nqcs that did not name its store
    return "" if head.startswith("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>nqcs study: ") \
        else None


def write_study_report(store, out=None) -> Path:
    """Write the HTML report of a study store beside it unless ``out`` is given; returns the path.

    The default name is :func:`default_report_path`'s (``runs.sqlite`` -> ``runs.html``, ``runs.db`` ->
    ``runs.db.html``), so that two stores in one folder have a report each. Never overwritten (a
    :class:`StoreError` says why): another store's own page (``runs`` beside ``runs.sqlite``; a page naming
    a store that has moved away is rewritten), a file nqcs did not write, the store's SQLite side files, a
    pipe or a device. A link is followed. ``out``'s folder is created if missing."""
    from ..fileio import write_text
    from ..report import _CSS
    from .store import StoreError
    from .sweep import load_study

    store = Path(store)
    df = load_study(store)
    studies = df.attrs.get("studies", [])
    name = df.attrs.get("study") or store.stem
    e = html.escape
    last = studies[-1] if studies else {}
    planned = last.get("planned")
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='nqcs-store' content='{e(str(store.resolve()))}'><title>nqcs study: {e(str(name))}</title>"
             f"<style>{_CSS}</style></head><body>", f"<h1>nqcs study: {e(str(name))}</h1>",
             f"<p>store <code>{e(str(store))}</code>: {len(df)} run(s) stored"
             + (f" of {planned} planned by the latest study file" if planned is not None else "")
             + f"; kind {e(str(last.get('kind', '?')))}; nqcs {e(str(last.get('nqcs_version', '?')))}.</p>"]
    other = df.attrs.get("other_plan_runs") or 0
    if other:
        parts.append(f"<div class='warn'><h3>runs of other plans left out</h3><p>The store also holds {other} run(s) "
                     "of another plan of this study (another base scenario, <code>[set]</code>, seed or nqcs version; "
                     "swept with <code>--allow-mixed</code>); this page shows the latest plan's runs only "
                     "(<code>load_study(store, plans=\"all\")</code> reads them all).</p></div>")
    if planned is not None and len(df) < planned:
        parts.append(f"<div class='warn'><h3>incomplete study</h3><p>{planned - len(df)} planned run(s) are not "
                     "stored yet: run <code>nqcs sweep</code> again to resume.</p></div>")
    counts = df["status"].value_counts() if len(df) else {}
    parts.append("<h2>Runs</h2><table><tr><th>status</th><th>runs</th></tr>"
                 + "".join(f"<tr><td>{e(str(k))}</td><td>{int(v)}</td></tr>" for k, v in counts.items()) + "</table>")
    codes = {}
    for w in df.get("warnings", []):
        for c in _text(w).split(","):
            if c:
                codes[c] = codes.get(c, 0) + 1
    if codes:
        parts.append("<div class='warn'><h3>run diagnostics</h3><ul>" + "".join(
            f"<li><code>{e(c)}</code>: {n} run(s)</li>" for c, n in sorted(codes.items())) + "</ul></div>")
    if len(df) and "wall_s" in df:
        w = df["wall_s"].astype(float)
        parts.append(f"<p>wall time per run: median {w.median():.3g} s, largest {w.max():.3g} s, total "
                     f"{w.sum():.4g} s.</p>")
    for title, alt, b64 in figures(df, studies) if len(df) else []:
        parts.append(f"<h2>{e(title)}</h2><img alt='{e(alt)}' src='data:image/png;base64,{b64}'>")
    if last.get("kind") == "masp" and len(df):
        cols = [c for c in df.columns if c.startswith(("masp_Delta[", "masp_T[", "masp_T_base["))]
        parts.append("<h2>Empirical MASP per point</h2><table><tr><th>point</th>" + "".join(
            f"<th>{e(c)}</th>" for c in cols + ["masp_scale", "masp_evaluations", "message"]) + "</tr>")
        for _, r in df.sort_values("point").iterrows():
            cells = [_fmt(r.get(c)) for c in cols + ["masp_scale", "masp_evaluations"]] + [e(_text(r["message"]))]
            parts.append(f"<tr><td>{int(r['point'])}</td>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
        parts.append("</table>")
    bad = df[df["status"] != "success"] if len(df) else df
    if len(bad):
        parts.append(f"<h2>Runs that did not succeed ({len(bad)})</h2><table><tr><th>point</th><th>replicate</th>"
                     "<th>status</th><th>message</th></tr>")
        for _, r in bad.head(50).iterrows():
            parts.append(f"<tr><td>{int(r['point'])}</td><td>{int(r['replicate'])}</td><td class='bad'>"
                         f"{e(_text(r['status']))}</td><td>{e(_text(r['message']))}</td></tr>")
        parts.append("</table>" + (f"<p>... and {len(bad) - 50} more (load_study lists them all).</p>"
                                   if len(bad) > 50 else ""))
    if last:
        spec = json.loads(last["spec"])
        text = spec.get("text") or json.dumps(spec.get("study"), indent=2)
        parts.append(f"<h2>Study file</h2><pre>{e(text)}</pre>")
    parts.append("</body></html>")
    default = out is None
    out = default_report_path(store) if default else Path(out)
    if out.is_symlink():                     # a link to a page: the page it points at is written, the link kept
        out = out.resolve()
    real, target = store.resolve(), out.resolve()
    if target == real:
        raise StoreError(f"{out}: that is the study store itself; give the report another file")
    if target.parent == real.parent and target.name in tuple(real.name + s_ for s_ in ("-journal", "-wal", "-shm")):
        raise StoreError(f"{out}: that is a file SQLite keeps beside the store; give the report another file")
    if out.exists() and not out.is_file():
        if out.is_dir():
            raise StoreError(f"{out}: cannot write the report (Is a directory)")
        raise StoreError(f"{out} exists and is not a regular file (a pipe, a device): nqcs never writes a report "
                         "there; give the report another file")
    owner = _report_owner(out)
    if owner and owner != str(real):
        # another store's page: refused where it is that store's own default page and that store still
        # exists (a folder moved or copied carries a page naming its old place: that one is rewritten)
        theirs = Path(owner)
        if theirs.is_file() and default_report_path(theirs).resolve() == target:
            raise StoreError(f"{out} is the report of another store ({owner}); "
                             + ("give this one's report another file (--out)" if default else
                                "remove it first or give this one's report another file"))
    if owner is None and out.exists():
        what = "a study store" if _is_sqlite(out) else "not a report that nqcs wrote"
        raise StoreError(f"{out} exists and is {what}; nqcs never overwrites it: remove it first or give the "
                         "report another file" + (" (--out)" if default else ""))
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_text(out, "\n".join(parts))


def _fmt(v):
    if v is None or (isinstance(v, float) and not np.isfinite(v)) or _text(v) == "":
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else html.escape(str(v))
