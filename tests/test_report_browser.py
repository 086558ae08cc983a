"""The release report in a real browser: headless Chromium loads report.html.

No console error, every image decoded (natural width > 0), no request
leaves the file, and a screenshot is saved; the verdict, the empc_lash
rows and figures, the discrepancy of a map recorded as verified that fails
today's checks and its DCM-import tables are laid out (rendered text, boxes
of non-zero size). The loader is checked first on a page that is broken on
purpose, so a loader that sees nothing cannot pass.
"""


import pytest

from chromium_cdp import load_page
from conftest import DISCREPANT_IMPORT_CHECKS, record_figure, require_tool

#: What the tests read from the rendered page (``innerText`` is what a reader sees, laid out).
_RENDERED = {
    "verdict": "document.getElementById('verdict').innerText",
    "verdict_colour": "getComputedStyle(document.getElementById('verdict')).backgroundColor",
    "detail": "document.getElementById('verdict-detail').innerText",
    "recorded": "document.getElementById('recorded-verdict').innerText",
    "discrepancy": "(e => e && [e.innerText, e.getBoundingClientRect().height,"
                   " getComputedStyle(e).backgroundColor])(document.getElementById('discrepancy'))",
    "comparison_head": "Array.from(document.querySelectorAll('#comparison tr:first-child th'), e => e.innerText)",
    "lash_rows": "Array.from(document.querySelectorAll('#lash-worst tr[id]'),"
                 " r => [r.id, r.getBoundingClientRect().height, Array.from(r.cells, c => c.innerText)])",
    "traversals": "Array.from(document.querySelectorAll('#responses figure.traversal'),"
                  " f => [f.querySelector('img').alt, f.getBoundingClientRect().height])",
    "failed": "Array.from(document.querySelectorAll('#checks tr[data-passed=false]'), r => r.cells[0].innerText)",
    "n_checks": "document.querySelectorAll('#checks tr[id]').length",
    "dcm_label": "(e => e && e.innerText)(document.getElementById('dcm-rel-label'))",
    "dcm_changes": "Array.from(document.querySelectorAll('#dcm-changes tr.dcm-change'), r => r.cells[6].innerText)",
    "dcm_checks": "Array.from(document.querySelectorAll('#dcm-checks tr[id]'),"
                  " r => [r.getBoundingClientRect().height, Array.from(r.cells, c => c.innerText)])",
}

PNG_1PX = ("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg==")


@pytest.fixture(scope="module")
def chromium():
    return require_tool("chromium", "the report's browser test (Debian package chromium)")


def test_loader_sees_broken_images_and_console_errors(chromium, tmp_path):
    page = tmp_path / "broken.html"
    page.write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>t</title><link rel='icon' href='data:,'></head><body>"
        f"<img alt='good' src='data:image/png;base64,{PNG_1PX}'>"
        "<img alt='bad' src='data:image/png;base64,AAAA'>"
        "<script>console.error('boom')</script></body></html>")
    load = load_page(chromium, page, 400, 300)
    assert load.title == "t"
    assert [(w, alt) for w, _, alt in load.images] == [(1, "good"), (0, "bad")]
    assert any("boom" in e for e in load.errors)


def test_report_renders_in_chromium(chromium, default_report, tmp_path_factory):
    from calib_cli.simulate_cmd import CHOICES

    path, verify = default_report
    load = load_page(chromium, path, 1280, 2000, evaluate=_RENDERED)
    assert load.errors == []
    seen = load.values
    assert seen["verdict"] == "all checks pass" and seen["verdict_colour"] == "rgb(220, 245, 227)"
    assert seen["detail"] == f"all {len(verify['checks'])} checks of calib verify pass"
    assert seen["recorded"] == "verified by calib sweep (sidecar verification.passed true, THESIS_VAN_VERIFIED 1u); " \
                               "today's checks agree"
    assert seen["discrepancy"] is None and seen["dcm_label"] is None
    assert seen["comparison_head"] == ["event", "metric", "unit", *CHOICES] and "empc_lash" in CHOICES
    lash_checks = [c["name"] for c in verify["checks"] if c["name"].startswith("sim_lash_")]
    assert [r[0] for r in seen["lash_rows"]] == [f"lash-{k}" for k in lash_checks] and lash_checks
    for _, height, cells in seen["lash_rows"]:
        assert height > 0 and cells[1] == "pass" and " x the map's 0.05 rad" in cells[7]
        assert cells[5] in ("ideal", "realistic") and "ideal: " in cells[8] and "realistic: " in cells[8]
    assert [alt.split(":")[0] for alt, _ in seen["traversals"]] == ["thesis, event tip_out", "thesis, event tip_in_200"]
    assert all(h > 200 and "empc_lash" in alt for alt, h in seen["traversals"])
    decoded = {alt for w, h, alt in load.images if w > 0 and h > 0}
    assert {alt for alt, _ in seen["traversals"]} <= decoded
    assert load.title == "thesis_van: calibration release report"
    assert len(load.images) >= 20
    undecoded = [alt for w, h, alt in load.images if not (w > 0 and h > 0)]
    assert undecoded == []
    assert all(u.startswith(("file:", "data:")) for u in load.requests), load.requests
    assert load.screenshot.startswith(b"\x89PNG\r\n\x1a\n")
    shot = tmp_path_factory.mktemp("screenshot") / "report.png"
    shot.write_bytes(load.screenshot)
    record_figure("report.html in chromium", f"{len(load.images)} images decoded, 0 console errors, "
                  f"{len(verify['checks'])} checks, screenshot {shot}")
    # the screenshot is the page, not a blank: more than a handful of colours in it
    from PIL import Image

    with Image.open(shot) as im:
        assert im.size == (1280, 2000)
        assert len(im.convert("RGB").getcolors(maxcolors=1 << 20) or []) > 50


def test_chromium_left_no_profile(chromium, tmp_path, monkeypatch):
    """Each run uses a fresh profile directory and removes it."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    page = tmp_path / "p.html"
    page.write_text("<!DOCTYPE html><title>x</title><link rel='icon' href='data:,'>")
    assert load_page(chromium, page, 200, 200).title == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.html"]


def test_discrepant_report_renders_in_chromium(chromium, discrepant_report):
    """A map recorded as verified (by calib import-dcm) that fails today's checks: one verdict, the
    discrepancy shown, the signed change of the x1.5 edit and the import checks with limits and results."""
    load = load_page(chromium, discrepant_report["path"], 1280, 1200, evaluate=_RENDERED)
    assert load.errors == []
    assert [alt for w, h, alt in load.images if not (w > 0 and h > 0)] == []
    assert all(u.startswith(("file:", "data:")) for u in load.requests), load.requests
    seen = load.values
    macro = discrepant_report["verified_macro"]
    assert seen["verdict"] == "FAILED" and seen["verdict_colour"] == "rgb(251, 225, 223)"
    failed = ", ".join(seen["failed"])
    assert "sim_lash_impact_ratio" in seen["failed"]
    assert seen["detail"] == f"{len(seen['failed'])} of {seen['n_checks']} checks of calib verify " \
                             f"fail{'s' if len(seen['failed']) == 1 else ''}: {failed}"
    text, height, colour = seen["discrepancy"]
    assert text == f"Discrepancy: recorded as verified by calib import-dcm ({macro}), fails today's checks: {failed}."
    assert height > 0 and colour == "rgb(251, 225, 223)"
    assert seen["recorded"].endswith(f"DISCREPANCY: fails today's checks: {failed}")
    assert [r[2][:2] for r in seen["lash_rows"] if r[0] == "lash-sim_lash_impact_ratio"] == [["sim_lash_impact_ratio", "FAIL"]]
    assert seen["dcm_label"] == "relative change (new \u2212 old) / old" and seen["dcm_changes"] == ["+50 %"]
    rows = {cells[0]: cells[1:] for height, cells in seen["dcm_checks"] if height > 0}
    assert rows["sim_lash_impact_ratio"] == ["FAIL", "0.45", "<= 0.05"]
    assert rows["grid_stability_empc"][0] == "pass" and rows["grid_stability_empc"][2].startswith("< ")
    assert rows["sim_retired_check"] == ["-", "1", "not among today's checks"]
    assert len(rows) == len(DISCREPANT_IMPORT_CHECKS)
