"""The release report in a real browser: headless Chromium loads report.html.

No console error, every image decoded (natural width > 0), no request
leaves the file, and a screenshot is saved. The loader is checked first on a
page that is broken on purpose, so a loader that sees nothing cannot pass.
"""


import pytest

from chromium_cdp import load_page
from conftest import record_figure, require_tool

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
    path, verify = default_report
    load = load_page(chromium, path, 1280, 2000)
    assert load.errors == []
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
