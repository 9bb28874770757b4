"""The main job's tables, headline and figures, built from synthetic results (no simulation)."""
import pytest

from nqcs import reproduce as rp


def _row(cid, tx, final, max5, samples=2300):
    return {"id": cid, "status": "success", "horizon": 23.0,
            "networks": [{"name": f"arm{i + 1}", "samples": samples, "transmissions": t,
                          "final_tracking_error": f, "max_tracking_error_last_5s": m}
                         for i, (t, f, m) in enumerate(zip(tx, final, max5))]}


def _rows(event_tx, event_final, event_max, tt_max=(0.17, 0.35)):
    return [_row("rr-event", event_tx, event_final, event_max),
            _row("rr-time", (2300, 2300), (0.0123, 0.0234), tt_max),
            _row("tod-event", event_tx, event_final, event_max, samples=2285),
            _row("tod-time", (2285, 2285), (0.0345, 0.0456), tt_max, samples=2285)]


def _cells(md, case, network):
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [case, network]:
            return cells
    raise AssertionError(f"no row {case} {network} in\n{md}")


def test_table1_markdown_shows_the_final_and_the_largest_error_per_network():
    by = {"example-text": _rows((428, 599), (0.7781, 1.2345), (1.786, 2.304)),
          "eq-33": _rows((2289, 2299), (0.1111, 0.2222), (0.1742, 0.3481))}
    md = rp._md_table(by, {"rr-event": [887, 1448], "tod-event": [1606, 1838], "time": [2000, 2000]})
    head = [c.strip() for c in md.splitlines()[0].strip("|").split("|")]
    for rd in by:
        assert f"final abs(eta_i), {rd}" in head and f"max abs(eta_i) last 5 s, {rd}" in head
    for k, cid in enumerate(rp.CASE_IDS):
        for i in range(2):
            cells = _cells(md, cid, f"arm{i + 1}")
            assert len(cells) == len(head)
            for rd, rows in by.items():
                n = rows[k]["networks"][i]
                assert cells[head.index(f"final abs(eta_i), {rd}")] == f"{n['final_tracking_error']:.4g}"
                assert cells[head.index(f"max abs(eta_i) last 5 s, {rd}")] == \
                    f"{n['max_tracking_error_last_5s']:.4g}"
