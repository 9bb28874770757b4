"""study.html in a real browser: headless Chromium opens it with no console errors and shows its figures.

Needs Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs them when missing), as
tests/test_report_browser.py does for a run's report.html.
"""
import pytest

from nqcs.studies import sweep, write_study_report
from studies_helpers import study
from test_report_browser import CHROMIUM, DRIVER, browser  # noqa: F401 - the shared headless browser fixture

pytestmark = pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs chromium and chromedriver (.ci/run installs "
                                                                   "them)")


def test_study_html_opens_without_console_errors_and_shows_its_figures(browser, tmp_path):  # noqa: F811
    doc = study()
    doc["base"]["simulation"]["max_norm"] = 1e8
    sweep(doc, tmp_path / "runs.sqlite", workers=1)
    page = write_study_report(tmp_path / "runs.sqlite")
    assert page == tmp_path / "runs.html"
    browser.get(page.as_uri())
    assert "nqcs study" in browser.title
    images = browser.execute_script(
        "return Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth, i.naturalHeight]);")
    alts = {a for a, *_ in images}
    assert {"Transmissions and tracking error against networks[0].timing.interval_max",
            "Transmissions and tracking error against networks[0].trigger.rho",
            "Heat maps over networks[0].timing.interval_max and networks[0].trigger.rho"} <= alts
    for alt, complete, w, h in images:
        assert complete and w > 300 and h > 150, (alt, w, h)
    assert "tiny-study" in browser.find_element("tag name", "pre").text          # the study file itself
    logs = [entry for entry in browser.get_log("browser") if entry["level"] in ("SEVERE", "ERROR")]
    assert logs == []
    shot = tmp_path / "study.png"
    browser.save_screenshot(str(shot))
    import matplotlib.image as mpimg

    img = mpimg.imread(shot)
    gray = img[..., :3].mean(axis=2)
    assert gray.std() > 0.05 and (gray < 0.5).mean() > 0.005       # text, axes and curves are drawn
