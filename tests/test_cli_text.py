"""What the CLI prints: user-supplied text shown as written (no rich markup, emoji codes or mathtext), tables whole."""
import pytest
from typer.testing import CliRunner

from test_scenario import BASE

from nqcs.cli import app

NAMES = ["net[/red]", "net[red]", "[bold]b", ":smile:", "a$^$"]


def _cells(output, col):
    """The text of table column ``col`` (0-based) over the body rows, wrapped fragments joined."""
    rows = [ln.split("│")[1:-1] for ln in output.splitlines() if ln.startswith("│")]
    return "".join(r[col].strip() for r in rows if len(r) > col)


@pytest.mark.parametrize("name", NAMES)
def test_names_with_markup_are_printed_as_written(name, tmp_path):
    f = tmp_path / "m.toml"
    f.write_text(BASE.replace('name = "a"', f'name = "{name}"').replace('name = "u"', f'name = "{name}u"')
                 .replace("horizon = 1.0", "horizon = 0.2"))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 0, r.output
    assert name in _cells(r.output, 0)
    r = CliRunner().invoke(app, ["run", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert name in _cells(r.output, 2) and "Traceback" not in r.output
    html = (tmp_path / "o" / "report.html").read_text()
    assert "<td>" + name.replace("&", "&amp;").replace("<", "&lt;") + "</td>" in html


def test_markup_in_error_messages_and_paths_is_printed_as_written(tmp_path):
    d = tmp_path / "[red]dir"
    d.mkdir()
    f = d / "bad.toml"
    f.write_text(BASE.replace('signals = ["yp"]', 'signals = ["yp[/red]"]'))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 2 and "[red]dir" in r.output and "yp[/red]" in r.output, r.output


def test_tables_are_never_cut_when_piped(tmp_path, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    long = "n" * 230                              # wider than any terminal: wrapped, never cut to '...'
    f = tmp_path / "long.toml"
    f.write_text(BASE.replace('name = "a"', f'name = "{long}"').replace("horizon = 1.0", "horizon = 0.2"))
    r = CliRunner().invoke(app, ["validate", str(f)])
    assert r.exit_code == 0 and "…" not in r.output and _cells(r.output, 0).startswith(long), r.output
    short = tmp_path / "short.toml"              # a table wider than 80 columns on one line each row
    short.write_text(BASE.replace('name = "a"', f'name = "{"m" * 60}"').replace("horizon = 1.0", "horizon = 0.2"))
    r = CliRunner().invoke(app, ["run", str(short), "--out", str(tmp_path / "o")])
    assert r.exit_code == 0 and "…" not in r.output and "m" * 60 in r.output, r.output


def test_the_command_lines_plain_notices_are_undone_when_the_command_ends():
    import warnings

    from typer.testing import CliRunner

    from nqcs.cli import app

    before = warnings.formatwarning
    for _ in range(2):
        r = CliRunner().invoke(app, ["validate", "examples/paper_fig2_tod.toml"])
        assert r.exit_code == 0, r.output
        assert warnings.formatwarning is before
