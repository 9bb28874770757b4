"""The ``nqcs`` command line (typer)."""
from __future__ import annotations

from pathlib import Path

import typer

from rich.text import Text  # plain text for messages that may hold brackets (paths like x[0])


def _console():
    """A rich console that never breaks a message into lines, and gives tables room when not on a terminal.

    Markup and emoji codes are off: every string it prints (messages, table cells and titles) is plain
    text, so a user's name like ``net[/red]`` or ``:smile:`` is shown as written; styles come from
    :class:`rich.text.Text` only.
    """
    import sys

    from rich.console import Console

    on_tty = sys.stdout.isatty()
    return Console(soft_wrap=True, width=None if on_tty else 200, markup=False, emoji=False)


app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None,
                  help="nqcs: event-triggered tracking control of networked and quantized control systems.")


@app.callback()
def _plain_notices(ctx: typer.Context):
    # nqcs's compile notices as one plain line while a command runs: the source location Python's warnings
    # add (the first frame outside nqcs: typer's own code here) says nothing to the user. Other warnings keep
    # Python's format; the formatter is put back when the command ends (a command run in-process, by a test
    # or a notebook, leaves the process as it was)
    import warnings

    from .errors import CompileNotice

    fmt = warnings.formatwarning

    def plain(message, category, filename, lineno, line=None):
        if issubclass(category, CompileNotice):
            return f"{message}\n"
        return fmt(message, category, filename, lineno, line)

    def restore():
        if warnings.formatwarning is plain:
            warnings.formatwarning = fmt

    warnings.formatwarning = plain
    ctx.call_on_close(restore)


@app.command()
def reproduce(
    out: Path = typer.Option(Path("out/reproduce"), "--out", help="Output folder."),
    rho_fraction: float = typer.Option(0.5, help="ETM gain rho_i as a fraction of rho_bar_i (unstated in the paper)."),
    max_step: float = typer.Option(1e-3, help="Largest RK4 step of the flows."),
    horizon_scale: float = typer.Option(1.0, help="Shorten the horizons (quick checks only; the paper's job is 1)."),
    workers: int = typer.Option(0, help="Processes for the independent runs (0: all cores)."),
    track_tol: float = typer.Option(1.0, help="'Still tracks' for the empirical MASP: max |eta| over the last 5 s."),
):
    """Run the paper's numerical example (Figs 1-2, Table 1) and write figures, tables and report.md.

    Example: nqcs reproduce --out out/reproduce
    """
    from .reproduce import ReproduceOptions
    from .reproduce import reproduce as _reproduce

    console = _console()
    if not 0.0 <= rho_fraction < 1.0:
        console.print(Text(f"--rho-fraction={rho_fraction} must lie in [0, 1) (rho_i < rho_bar_i, eq 27)", style="red"))
        raise typer.Exit(2)
    if not max_step > 0:
        console.print(Text(f"--max-step={max_step} must be positive", style="red"))
        raise typer.Exit(2)
    if not 0.0 < horizon_scale <= 1.0:
        console.print(Text(f"--horizon-scale={horizon_scale} must lie in (0, 1]", style="red"))
        raise typer.Exit(2)
    if workers < 0 or not track_tol > 0:
        console.print(Text(f"--workers={workers} must be >= 0 and --track-tol={track_tol} positive", style="red"))
        raise typer.Exit(2)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("reproduce"), BarColumn(), MofNCompleteColumn(), TextColumn("runs"),
                  TimeElapsedColumn(), console=console, transient=True) as bar:
        task = bar.add_task("runs", total=None)
        _reproduce(out, ReproduceOptions(rho_fraction=rho_fraction, max_step=max_step, horizon_scale=horizon_scale,
                                         workers=workers or None, track_tol=track_tol), echo=bar.console.print,
                   progress=lambda done, total: bar.update(task, completed=done, total=total))
    console.print(f"wrote {out}/report.md with table1.json/.md, fig1_rr.png, fig2_tod.png, constants.json, "
                  "masp_mad.json, tradeoff.png, design_checks.json, empirical_masp.png")


# -- nqcs design ---------------------------------------------------------------------------
# One set of names: the TOML key of a constant is its flag without the dashes (--lambda <-> lambda).
# NetworkConstants keeps its Python names (lam, phi0_0, phi1_0); these maps translate.
_DESIGN_KEYS = {"L0": "L0", "L1": "L1", "gamma0": "gamma0", "gamma1": "gamma1", "lambda": "lam", "L_bar0": "L_bar0",
                "varrho0": "varrho0", "varrho1": "varrho1", "rho": "rho", "phi0": "phi0_0", "phi1": "phi1_0"}
_API_KEY = {api: key for key, api in _DESIGN_KEYS.items()}
_TABLE_KEYS = ("name", "protocol", "ell")           # optional keys of a [[network]] table (flags --name ...)
# keys that are not (or no longer) inputs: the right key or what they are, never a guess
_KEY_HINTS = {"lam": "did you mean 'lambda'?", "phi0_0": "did you mean 'phi0'?", "phi1_0": "did you mean 'phi1'?",
              "L-bar0": "did you mean 'L_bar0'?", "Lbar0": "did you mean 'L_bar0'?",
              "rho_bar": "rho_bar is computed (eq 27), not an input", "lambda_bar": "lambda_bar is computed (eq 26), "
              "not an input", "T": "T_i is the result, not an input", "Delta": "Delta_i is the result, not an input"}


def _key_hint(key: str, valid) -> str | None:
    """The one key a misspelt ``key`` stands for, or ``None`` where that is not clear (phi2: phi0 or phi1?)."""
    import difflib

    if key in _KEY_HINTS:
        return _KEY_HINTS[key]
    folded = {v.lower().replace("-", "_"): v for v in valid}
    if key.lower().replace("-", "_") in folded:
        return f"did you mean '{folded[key.lower().replace('-', '_')]}'?"
    ranked = sorted(((difflib.SequenceMatcher(None, key, v).ratio(), v) for v in valid), reverse=True)
    if ranked and ranked[0][0] >= 0.75 and (len(ranked) == 1 or ranked[0][0] > ranked[1][0]):
        return f"did you mean '{ranked[0][1]}'?"
    return None


def _user_keys(kw: dict) -> dict:
    """NetworkConstants keyword arguments under the names the user writes (TOML keys and flags)."""
    return {_API_KEY.get(k, k): v for k, v in kw.items()}


def _user_message(msg: str) -> str:
    """A NetworkConstants error under the user's names: ``phi0_0=0.9`` reads ``phi0=0.9``."""
    import re

    return re.sub(r"\bphi([01])_0\b", r"phi\1", msg)


def _load_constants(config: Path) -> list[dict]:
    """The ``[[network]]`` tables of a design config, as :class:`nqcs.design.NetworkConstants` keyword arguments."""
    import tomllib

    try:
        doc = tomllib.loads(config.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{config}: {err}") from None
    valid = list(_DESIGN_KEYS) + list(_TABLE_KEYS)
    nets = doc.get("network")
    other = sorted(set(doc) - {"network"})
    if other or not isinstance(nets, list) or not nets:
        hint = (" (a scenario file has [[networks]]; a design config has [[network]] tables of constants)"
                if "networks" in doc else "")
        raise ValueError(f"{config}: expected only [[network]] tables, one per network, with the keys "
                         f"{', '.join(valid)}" + (f"; unknown top-level key(s) {other}" if other else "") + hint)
    out = []
    for k, net in enumerate(nets):
        if not isinstance(net, dict):
            raise ValueError(f"{config}: network[{k}] must be a table of constants, got {net!r}")
        unknown = sorted(set(net) - set(valid))
        if unknown:
            msg = ", ".join(f"'{u}'" + (f" ({h})" if (h := _key_hint(u, valid)) else "") for u in unknown)
            raise ValueError(f"{config}: network[{k}]: unknown key(s) {msg}; the keys are the flags' names: "
                             f"{', '.join(valid)}")
        missing = [f for f in _DESIGN_KEYS if f not in net]
        if missing:
            raise ValueError(f"{config}: network[{k}]: missing constant(s) {missing}")
        extra = {f: net[f] for f in ("protocol", "ell") if f in net}   # the protocol's lambda floor (optional)
        out.append({"name": str(net.get("name", f"network{k + 1}")),
                    **{api: net[key] for key, api in _DESIGN_KEYS.items()}, **extra})
    return out


def _at_choice(dz, c, phi0: float, phi1: float, b=None) -> dict:
    """The certified pair of Theorem 1 at one choice of ``phi_i0(0), phi_i1(0)``."""
    b = b if b is not None else dz.masp_mad(c.replace(phi0_0=phi0, phi1_0=phi1))
    return {"phi0": phi0, "phi1": phi1, "T": b.T, "Delta": b.Delta}


def _design_network(dz, kw: dict) -> dict:
    """One network of ``nqcs design``: the pair at the given phi(0), the best phi(0), and what is licensed."""
    entry = {"name": str(kw.get("name")), "inputs": _user_keys(kw)}
    try:
        c = dz.NetworkConstants(**kw)
    except (ValueError, TypeError) as err:
        return {**entry, "valid_input": False, "input_error": _user_message(str(err))}
    b = dz.masp_mad(c)
    tr = dz.tradeoff(c)
    # the best choices of phi(0) (grid, boundary and a refinement: nqcs.design.best_choices), and the given
    # choice where it certifies (a search may miss a choice as good as the user's)
    best = dz.best_choices(c, tradeoff_result=tr)
    tr["phi_choice"] = [None if ch is None else {"phi0": ch["phi0_0"], "phi1": ch["phi1_0"]} for ch in tr["phi_choice"]]
    given = _at_choice(dz, c, c.phi0_0, c.phi1_0, b) if b.certified else None
    cands = [p for p in (best["max_T"], best["max_Delta"], given) if p is not None]
    best = {"max_T": max(cands, key=lambda p: (p["T"], p["Delta"]), default=None),
            "max_Delta": max(cands, key=lambda p: (p["Delta"], p["T"]), default=None),
            "reason": None if cands else tr["reason"]}
    # a certificate licenses the trigger of eq (25) with these constants and sampling with T_i, Delta_i
    pair, source = (given, "given phi(0)") if given else (best["max_T"], "best phi(0) for T")
    licensed = None
    if pair is not None:
        licensed = {"source": source, **pair, "protocol": c.protocol,
                    "trigger": {"kind": "paper-etm", "gamma": c.gamma0, "rho": c.rho, "lambda_bar": c.lambda_bar}}
    return {**entry, "valid_input": True, "rho_bar": c.rho_bar, "lambda_bar": c.lambda_bar, "bound": b.as_dict(),
            "best_phi": best, "tradeoff": tr, "certified": licensed is not None, "licensed": licensed,
            "reason": None if licensed else f"at the given phi(0): {b.reason}; over all admissible phi(0): "
                                            f"{tr['reason']}"}


def _best_rows(best: dict) -> list:
    """``(label, pair)`` for the best choices of phi(0), one row where one choice is best for both."""
    if best["max_T"] is None:
        return []
    if best["max_T"] == best["max_Delta"]:
        return [("largest T_i and Delta_i", best["max_T"])]
    return [("largest T_i", best["max_T"]), ("largest Delta_i", best["max_Delta"])]


def _scenario_fragment(results: list[dict]) -> str:
    """The licensed networks as ``[[networks]]`` tables of a scenario file (TOML), nodes left to the user."""
    import json

    lines = ["# Written by nqcs design: what Theorem 1 certifies, in the scenario format of `nqcs run`",
             "# (examples/*.toml). Paste each [[networks]] table into a scenario and add its nodes; keep",
             "# the protocol and the W_i of the ETM that the constants were derived for.", ""]
    if not any(r.get("licensed") for r in results):
        lines.append("# no certificate: Theorem 1 licenses no network (see design.json for the reasons)")
    for r in results:
        lic = r.get("licensed")
        if lic is None:
            why = r.get("input_error") or r.get("reason")
            lines += [f"# network {r['name']!r}: " + ("invalid input" if not r["valid_input"] else "no certificate")
                      + f", nothing licensed: {why}", ""]
            continue
        at = ("the given phi(0)" if lic["source"] == "given phi(0)" else
              "the best choice found for T_i; the given phi(0) certifies nothing")
        lines += [f"# network {r['name']!r}: T_i = {lic['T']:.6g}, Delta_i = {lic['Delta']:.6g}, certified with "
                  f"phi_i0(0) = {lic['phi0']:.6g}, phi_i1(0) = {lic['phi1']:.6g} ({at})"]
        for label, p in _best_rows(r["best_phi"]):
            if (p["T"], p["Delta"]) != (lic["T"], lic["Delta"]):
                lines.append(f"#   also certified ({label}): interval_max = {p['T']!r}, delay_max = {p['Delta']!r} "
                             f"at phi_i0(0) = {p['phi0']:.6g}, phi_i1(0) = {p['phi1']:.6g}")
        trig = lic["trigger"]
        lines += ["[[networks]]", f"name = {json.dumps(r['name'])}"]
        lines.append(f"protocol = {json.dumps(lic['protocol'])}" if lic["protocol"] else
                     '# protocol = "round-robin" or "try-once-discard": the one lambda_i belongs to (not given)')
        lines += [f'timing = {{ law = "constant", interval_max = {float(lic["T"])!r}, '
                  f'delay_max = {float(lic["Delta"])!r} }}',
                  f'trigger = {{ kind = "paper-etm", gamma = {float(trig["gamma"])!r}, rho = {float(trig["rho"])!r}, '
                  f'lambda_bar = {float(trig["lambda_bar"])!r} }}',
                  "# nodes = [ { name = ..., signals = [...] }, ... ]  (this network's nodes: see examples/*.toml)",
                  ""]
    return "\n".join(lines)


@app.command()
def design(
    example: str = typer.Option(None, "--example", help="Built-in example: 'robot-arms' (its two arms)."),
    protocol: str = typer.Option(None, "--protocol", help="'rr' or 'tod' (key: protocol). With --example: which "
                                 "case (default rr); with constant flags: the network's protocol (with --ell, "
                                 "lambda below sqrt((ell-1)/ell) is refused)."),
    ell: int = typer.Option(None, "--ell", help="Nodes ell_i of the network (key: ell); with --protocol, lambda "
                            "below sqrt((ell-1)/ell) is refused."),
    config: Path = typer.Option(None, "--config", help="TOML file with one [[network]] table per network; its "
                                "keys are these flags' names: L0, L1, gamma0, gamma1, lambda, L_bar0, varrho0, "
                                "varrho1, rho, phi0, phi1 and optional name, protocol, ell."),
    rho_fraction: float = typer.Option(None, "--rho-fraction", help="With --example only: rho_i / rho_bar_i "
                                       "(default 0.5)."),
    name: str = typer.Option(None, "--name", help="Network name (key: name; default 'network')."),
    L0: float = typer.Option(None, "--L0", help="L_i0 >= 0 (Assumption 6)."),
    L1: float = typer.Option(None, "--L1", help="L_i1 >= 0 (Assumption 6)."),
    gamma0: float = typer.Option(None, "--gamma0", help="gamma_i0 > 0 (Assumption 7); also the ETM's gamma."),
    gamma1: float = typer.Option(None, "--gamma1", help="gamma_i1 > 0 (Assumption 7)."),
    lam: float = typer.Option(None, "--lambda", help="lambda_i in (0, 1): the protocol's contraction (Assumption 5)."),
    L_bar0: float = typer.Option(None, "--L_bar0", "--L-bar0", help="Lbar_i0, any sign (Assumption 7, eq 24)."),
    varrho0: float = typer.Option(None, "--varrho0", help="varrho_i0 > 0 of eq (28), below "
                                  "lambda_bar^-2 phi0^-2 - 1."),
    varrho1: float = typer.Option(None, "--varrho1", help="varrho_i1 > 0 of eq (28), below "
                                  "lambda_bar^-2 phi1^-2 - 1."),
    rho: float = typer.Option(None, "--rho", help="rho_i in [0, rho_bar_i): the ETM's gain (eq 25, 27)."),
    phi0_0: float = typer.Option(None, "--phi0", help="phi_i0(0) in (1, 1/lambda_bar): eq (28)'s initial value, b=0."),
    phi1_0: float = typer.Option(None, "--phi1", help="phi_i1(0) in (1, 1/lambda_bar): eq (28)'s initial value, b=1."),
    out: Path = typer.Option(None, "--out", help="Write design.json, tradeoff.png and scenario_fragment.toml here."),
    lmi: Path = typer.Option(None, "--lmi", help="Scenario TOML of a linear system: compute the constants from LMIs "
                             "(needs the [lmi] extra) and write lmi.json, lmi.md, tradeoff_lmi.png and "
                             "scenario_fragment.toml to --out; --varrho0/--varrho1 set eq (28)'s varrho "
                             "(default 1e-3). Exit 0 the scenario's own (T_i, Delta_i) certified, 1 not, "
                             "2 invalid input (docs/lmi.md)."),
):
    """Theorem 1: rho_bar, lambda_bar, the largest certified MASP T_i and MAD Delta_i, and what they license.

    For each network: the certified pair (T_i, Delta_i) at the given phi_i0(0), phi_i1(0); the best
    choice of phi(0) (largest T_i, largest Delta_i; tradeoff.png draws the whole trade-off); and the
    trigger PaperETM(gamma=gamma0, rho=rho, lambda_bar=lambda_bar) with Network(T=..., Delta=...)
    that the certificate licenses, also written as scenario_fragment.toml (docs/design.md).

    Examples: nqcs design --example robot-arms --protocol tod --out out/design ;
    nqcs design --config arms.toml ;
    nqcs design --L0 1 --L1 2 --gamma0 3 --gamma1 4 --lambda 0.5 --L_bar0 0 --varrho0 0.1 --varrho1 0.1
    --rho 0.1 --phi0 1.2 --phi1 1.2

    Exit codes: 0 every network certified (at the given or at the best phi(0)); 1 some network has no
    certificate (the reason is printed); 2 invalid input (nothing certified is claimed for it).
    """
    console = _console()
    flags = dict(L0=L0, L1=L1, gamma0=gamma0, gamma1=gamma1, lam=lam, L_bar0=L_bar0, varrho0=varrho0,
                 varrho1=varrho1, rho=rho, phi0_0=phi0_0, phi1_0=phi1_0)
    given = [_API_KEY[k] for k, v in flags.items() if v is not None]
    given += [k for k, v in (("name", name), ("protocol", protocol), ("ell", ell), ("rho-fraction", rho_fraction))
              if v is not None]
    if lmi is not None:
        given = [g for g in given if g not in ("varrho0", "varrho1")]     # free choices of eq (28), not LMI outputs
        if example is not None or config is not None or given:
            used = (["example"] if example is not None else []) + (["config"] if config is not None else []) + given
            console.print(Text(f"--lmi cannot be combined with --{' --'.join(used)}: the LMIs give the constants "
                               "(only --varrho0, --varrho1 and --out go with --lmi)", style="red"))
            raise typer.Exit(2)
        from .design.lmi_cli import design_lmi

        raise typer.Exit(design_lmi(lmi, out, console, varrho0=varrho0, varrho1=varrho1))

    from . import design as dz

    try:
        if example is not None and config is not None:
            raise ValueError("give --example or --config, not both")
        if example is not None or config is not None:
            allowed = {"protocol", "rho-fraction"} if example is not None else set()
            bad = [g for g in given if g not in allowed]
            if bad:
                raise ValueError(f"--{' --'.join(bad)}: cannot be combined with "
                                 f"{'--example' if example is not None else '--config'} (they would be ignored"
                                 + ("; a [[network]] table has the keys name, protocol, ell" if config else "") + ")")
        elif rho_fraction is not None:
            raise ValueError("--rho-fraction is for --example only; with your constants give --rho")
        if example is not None:
            if example != "robot-arms":
                raise ValueError(f"--example={example!r}: the built-in example is 'robot-arms'")
            if (protocol or "rr") not in ("rr", "tod"):
                raise ValueError(f"--protocol={protocol!r}: use 'rr' or 'tod'")
            from .examples import robot_arms as ra

            inputs = ra.theorem1_inputs(protocol or "rr", 0.5 if rho_fraction is None else rho_fraction)
        elif config is not None:
            inputs = _load_constants(config)
        else:
            missing = [f"--{_API_KEY[k]}" for k, v in flags.items() if v is None]
            if missing:
                raise ValueError(f"give --example, --config, or every constant; missing: {' '.join(missing)}")
            inputs = [dict(name=name or "network", **flags,
                           **{k: v for k, v in (("protocol", protocol), ("ell", ell)) if v is not None})]
    except ValueError as err:
        console.print(Text(str(err), style="red"))
        raise typer.Exit(2)

    results = [_design_network(dz, kw) for kw in inputs]
    _print_design(console, results)
    fragment = _scenario_fragment(results)
    console.print(Text("\nscenario fragment (the certified networks in the format of `nqcs run`):", style="bold"))
    console.print(Text(fragment), highlight=False)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        from .fileio import write_json, write_text

        write_json(out / "design.json", results)
        write_text(out / "scenario_fragment.toml", fragment)
        _tradeoff_figure(out / "tradeoff.png", results)
        console.print(Text(f"wrote {out / 'design.json'}, {out / 'tradeoff.png'} and {out / 'scenario_fragment.toml'}"))
    if example is None and config is None and (protocol is None or ell is None):
        console.print("note: no lambda floor applied; give --protocol and --ell to refuse a lambda below "
                      "sqrt((ell-1)/ell)")
    if not all(r["valid_input"] for r in results):
        raise typer.Exit(2)                     # an invalid network is an invalid input, even beside valid ones
    if not all(r["certified"] for r in results):
        for r in results:
            if not r["certified"]:
                console.print(Text(f"network {r['name']!r}: no certificate: {r['reason']}", style="red"))
        raise typer.Exit(1)


def _print_design(console, results):
    from rich.table import Table

    f = lambda v: "-" if v is None else f"{v:.5g}"  # noqa: E731
    t1 = Table(title="Theorem 1 (eq 26-29) at the given phi_i0(0), phi_i1(0)")
    for col in ("network", "rho_bar", "lambda_bar", "phi0", "phi1", "T_i (MASP)", "Delta_i (MAD)",
                "certified / why not"):
        t1.add_column(col, overflow="fold")  # wrap a long name, never cut it
    t2 = Table(title="The best choice of phi_i0(0), phi_i1(0) (admissible grid, as in tradeoff.png)")
    for col in ("network", "best for", "phi0", "phi1", "T_i (MASP)", "Delta_i (MAD)"):
        t2.add_column(col, overflow="fold")  # wrap a long name, never cut it
    for r in results:
        if not r["valid_input"]:
            t1.add_row(r["name"], "-", "-", "-", "-", "-", "-", f"invalid input: {r['input_error']}")
            t2.add_row(r["name"], "-", "-", "-", "-", "-")
            continue
        b, ins = r["bound"], r["inputs"]
        t1.add_row(r["name"], f"{r['rho_bar']:.4g}", f"{r['lambda_bar']:.4g}", f(ins["phi0"]), f(ins["phi1"]),
                   f(b["T"]), f(b["Delta"]), "yes" if b["certified"] else str(b["reason"]))
        best = r["best_phi"]
        if best["max_T"] is None:
            t2.add_row(r["name"], "none certifies", "-", "-", "-", "-")
        for label, p in _best_rows(best):
            t2.add_row(r["name"], label, f(p["phi0"]), f(p["phi1"]), f(p["T"]), f(p["Delta"]))
    console.print(t1)
    console.print(t2)
    console.print(Text("licensed by the certificate (trigger eq 25, sampling within T_i, delays within Delta_i):",
                       style="bold"))
    for r in results:
        lic = r.get("licensed")
        if lic is None:
            console.print(Text(f"  {r['name']}: nothing (" + ("invalid input" if not r["valid_input"] else
                                                              "no certificate") + ")"))
            continue
        tr = lic["trigger"]
        console.print(Text(f"  {r['name']} ({lic['source']}): PaperETM(gamma={tr['gamma']:.6g}, rho={tr['rho']:.6g}, "
                           f"lambda_bar={tr['lambda_bar']:.6g}), Network(T={lic['T']:.6g}, Delta={lic['Delta']:.6g})"))


def _tradeoff_figure(path, results):
    from .fileio import save_figure
    from .plotting import _plt, plain

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    drawn = False
    for r in results:
        tr = r.get("tradeoff")
        if not tr:
            continue
        pts = [(d, t) for d, t in zip(tr["Delta"], tr["T"]) if t is not None]
        if pts:
            line, = ax.plot([p[0] for p in pts], [p[1] for p in pts], "-o", ms=3,
                            label=plain(f"{tr['name']}: best phi(0)"))
            drawn = True
        b = r["bound"]
        if b["certified"]:                      # the table's pair, so that figure and table agree
            ax.plot([b["Delta"]], [b["T"]], "x", ms=8, mew=2, color=line.get_color() if pts else None,
                    label=plain(f"{tr['name']}: given phi(0)"))
            drawn = True
    if not drawn:
        ax.text(0.5, 0.5, "no certified (T, Delta) pair", transform=ax.transAxes, ha="center")
    ax.set_xlabel("MAD Delta_i")
    ax.set_ylabel("largest certified MASP T_i")
    ax.grid(True, alpha=0.3)
    if drawn:
        ax.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def _print_errors(console, err):
    console.print(Text(f"invalid scenario {err.source}:", style="red"))
    for line in err.errors:
        console.print(Text("  - ", style="red") + Text(line), highlight=False)


@app.command()
def validate(scenario: Path = typer.Argument(..., help="Scenario TOML file.")):
    """Check a scenario file; print the model it describes, or every problem with the path of the field.

    Example: nqcs validate examples/paper_fig1_rr.toml

    Exit codes: 0 valid, 2 invalid.
    """
    from rich.table import Table

    from .scenario import ScenarioError, load_scenario

    console = _console()
    try:
        sc, system = load_scenario(scenario)
    except ScenarioError as err:
        _print_errors(console, err)
        raise typer.Exit(2)
    t = Table(title=f"{sc.name}: valid")
    for col in ("network", "nodes", "protocol", "trigger", "T (MASP)", "Delta (MAD)", "timing"):
        t.add_column(col, overflow="fold")  # wrap a long name, never cut it
    for n in system.networks:
        t.add_row(n.name, ", ".join(f"{nd.name}({'+'.join(nd.signals)})" for nd in n.nodes), n.protocol.name,
                  n.trigger.name, f"{n.T:g}", f"{n.Delta:g}", n.timing.name)
    console.print(t)
    def named(role, s_):                  # "plant: 2 states", or "plant 'arms': 8 states" where it has a name
        return f"{role}{'' if s_.name in (role, '') else f' {s_.name!r}'}: {s_.n_states} states"

    console.print(Text(f"{named('plant', system.plant)}; {named('controller', system.controller)}; horizon "
                       f"{sc.simulation.horizon:g}; seeds {sc.simulation.seeds}"))


@app.command()
def run(
    scenario: Path = typer.Argument(..., help="Scenario TOML file."),
    out: Path = typer.Option(None, "--out", help="Output folder (default out/<scenario name>)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a previous run's files in --out."),
):
    """Simulate a scenario (every seed) and write results, the resolved parameters and report.html.

    Example: nqcs run examples/paper_fig1_rr.toml --out out/fig1

    Exit codes: 0 success, 2 invalid scenario or output folder (nothing written), 1 a run diverged,
    130 interrupted (the folder's summary.json says which seeds finished).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from .scenario import OutputError, RunInterrupted, ScenarioError, default_out, read_scenario, run_scenario

    console = _console()
    try:
        loaded = read_scenario(scenario)          # read once: the file may be the folder's own scenario.toml
    except ScenarioError as err:
        _print_errors(console, err)
        raise typer.Exit(2)
    except KeyboardInterrupt:
        console.print(Text("interrupted before anything was written", style="yellow"))
        raise typer.Exit(130)
    sc = loaded[0]
    out = out or default_out(sc)
    horizon = sc.simulation.horizon
    try:
        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("t = {task.completed:.3g}"),
                      TimeElapsedColumn(), console=console, transient=True) as prog:
            tasks = [prog.add_task(f"seed {s}", total=horizon) for s in sc.simulation.seeds]
            summary = run_scenario(scenario, out, progress=lambda k, t: prog.update(tasks[k], completed=t),
                                   overwrite=overwrite, loaded=loaded)
    except OutputError as err:
        console.print(Text(str(err), style="red"))
        raise typer.Exit(2)
    except KeyboardInterrupt as err:
        if isinstance(err, RunInterrupted) and err.written:
            console.print(Text(f"interrupted: {out}/ holds the seeds {err.seeds_done} that finished; its summary.json "
                               'says "state": "interrupted", "complete": false', style="yellow"))
        else:
            console.print(Text(f"interrupted before anything was written to {out}/", style="yellow"))
        raise typer.Exit(130)
    except Exception as err:  # noqa: BLE001 - a user function that raises during the run, a full disk, ...
        console.print(Text(f"the run failed: {type(err).__name__}: {err}", style="red"))
        console.print(Text(f'{out}/summary.json says "state": "failed" and lists the seeds that finished'))
        raise typer.Exit(1)
    table = Table(title=f"{sc.name}: {len(summary['runs'])} run(s)")
    for col in ("seed", "status", "network", "samples", "transmissions", "saturations", "final |y_p-y_r|",
                "max |y_p-y_r|"):
        table.add_column(col, overflow="fold")  # wrap a long name, never cut it
    fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
    for r in summary["runs"]:
        for n in r["networks"]:
            table.add_row(str(r["seed"]), r["status"], n["name"], str(n["samples"]), str(n["transmissions"]),
                          str(n["saturations"]), fmt(n.get("final_tracking_error")), fmt(n.get("max_tracking_error")))
        table.add_row(str(r["seed"]), r["status"], "whole loop: |eta|", "", "", "",
                      fmt(r["final_tracking_error"]), fmt(r["max_tracking_error"]))
    console.print(table)
    console.print("the error columns: each network's outputs (plant against reference), then the tracking error "
                  "eta of the whole loop (x_p - x_r, or y_p - y_r where the state dimensions differ)")
    _print_warnings(console, summary["runs"])
    compiled = [r.get("engine_info") or {} for r in summary["runs"]]
    compiled = [i for i in compiled if i.get("kernel_compiled_now")]
    if compiled:                          # the compile announced at the start: how long it took
        console.print(Text(f"compiled the kernels of this model in {sum(i.get('compile_s') or 0.0 for i in compiled):.1f} s "
                           "(once on this machine: later runs load them)"))
    console.print(f"wrote {out}/ (scenario.toml, resolved.json, meta.json, results/, summary.json, report.html)")
    if not summary["success"]:
        for r in summary["runs"]:
            if r["status"] != "success":
                console.print(Text(f"seed {r['seed']}: {r['message']}", style="red"))
        raise typer.Exit(1)


def _print_warnings(console, runs):
    """The run diagnostics of every seed under the table (messages as plain text: 'yp[0]' is not markup)."""

    n = sum(len(r.get("warnings", [])) for r in runs)
    if not n:
        return
    console.print(Text(f"{n} warning(s):", style="bold yellow"))
    for r in runs:
        for w in r.get("warnings", []):
            line = Text("  ")
            line.append(f"seed {r['seed']}, {w['code']}", style="yellow")
            line.append(f": {w['message']}")
            console.print(line)


@app.command()
def report(run_dir: Path = typer.Argument(..., help="A folder written by 'nqcs run', or a study store "
                                           "(runs.sqlite) written by 'nqcs sweep'."),
           out: Path = typer.Option(None, "--out", help="A study store's report: the HTML file to write (default: "
                                    "beside the store, runs.sqlite -> runs.html).")):
    """(Re)build the self-contained report.html of a run folder, or the HTML report of a study store.

    Examples: nqcs report out/fig1 ; nqcs report runs.sqlite (writes runs.html beside it) ;
    nqcs report runs.sqlite --out pages/runs.html
    """
    from .report import write_report

    from .report import RunFolderError

    console = _console()
    if run_dir.is_file() or (not run_dir.exists() and run_dir.suffix.lower() in (".sqlite", ".sqlite3", ".db")):
        # a study store (or a missing one: said so, not "not a run folder"): nqcs.studies.report
        from .studies.cli import report_store

        raise typer.Exit(report_store(run_dir, console, out))
    if out is not None:
        console.print(Text(f"--out {out}: only a study store's report goes elsewhere; a run folder's report is "
                           f"its own report.html ({run_dir / 'report.html'})", style="red"))
        raise typer.Exit(2)
    try:
        console.print(f"wrote {write_report(run_dir)}")
    except RunFolderError as err:
        console.print(Text(str(err), style="red"))
        raise typer.Exit(2)


@app.command(context_settings={"help_option_names": ["--help", "-h"]})
def sweep(
    args: list[str] = typer.Argument(..., metavar="STUDY.toml | export STORE",
                                     help="A study file; or 'export' and a store (with --parquet)."),
    store: Path = typer.Option(None, "--store", help="The SQLite store of the runs (created if missing; a study "
                               "run again skips every run stored there)."),
    executor: str = typer.Option("local", "--executor", help="'local' (processes on this machine) or 'dask' "
                                 "(a LocalCluster of --workers, or the cluster at --scheduler)."),
    workers: int = typer.Option(None, "--workers", help="Worker processes (default: all cores)."),
    scheduler: str = typer.Option(None, "--scheduler", help="With --executor dask: the address of a running "
                                  "scheduler, e.g. tcp://host:8786."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar; only the summary line."),
    parquet: Path = typer.Option(None, "--parquet", help="With 'export': the parquet file to write."),
    force: bool = typer.Option(False, "--force", help="With 'export': write over an existing --parquet file "
                               "(never over the store itself)."),
    allow_mixed: bool = typer.Option(False, "--allow-mixed", help="Sweep into a store that holds runs of another "
                                     "plan of the study (another [set], base, seed or nqcs version); the report and "
                                     "load_study then show the latest plan's runs."),
):
    """Run a study (a grid, random axes, replicates; docs/studies.md) into a resumable SQLite store.

    Examples: nqcs sweep examples/study_rr_T_delta.toml --store runs.sqlite ;
    nqcs sweep study.toml --store runs.sqlite --executor dask --scheduler tcp://host:8786 ;
    nqcs sweep export runs.sqlite --parquet runs.parquet

    Exit codes: 0 every planned run is stored (failed runs are rows with their status); 2 invalid
    study, store or options (nothing run, nothing written); 1 the sweep stopped on an error (a full
    disk, ...) or left planned runs unstored; 130 interrupted (Ctrl-C), 143 terminated (SIGTERM): the
    workers are stopped, what finished is stored: run the same command again to resume.
    """
    from .studies.cli import export_command, sweep_command

    console = _console()
    if args and args[0] == "export":
        raise typer.Exit(export_command(args[1:], parquet, store, console, force=force))
    if force:
        console.print(Text("--force goes with 'nqcs sweep export STORE --parquet OUT --force'", style="red"))
        raise typer.Exit(2)
    raise typer.Exit(sweep_command(args, store, executor, workers, scheduler, quiet, parquet, console,
                                   allow_mixed=allow_mixed))


@app.command()
def version():
    """Print the package version."""
    from . import __version__

    typer.echo(__version__)


if __name__ == "__main__":  # pragma: no cover
    app()
