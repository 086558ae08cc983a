"""``calib report``: the page holds what the other commands compute (oracles: verify.json of
``calib verify``, the map's generated header, ``calib design``, the built-in config), is
self-contained, deterministic, and bad input leaves OUTDIR as it was."""

import base64
import html as htmllib
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from calib.config import default_config_text, load_config
from calib.config_units import CONFIG_UNITS, config_differences, flat_config
from calib_cli.main import main
from firmware_sim.evaluation.sim_checks import LASH_CHECKS
from codegen.report_html import format_value, limit_holds, relative_change, unit_html, verdict
from conftest import DISCREPANT_IMPORT_CHECKS, run_cli

MAPS = Path(__file__).resolve().parent.parent / "maps"


class _Page(HTMLParser):
    """Elements by id (tag, attributes, text), every img src, every script/link/iframe."""

    def __init__(self, html):
        super().__init__()
        self.by_id, self.images, self.external, self.scripts = {}, [], [], 0
        self._open = []  # ids of the open elements, innermost last
        self.feed(html)

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images.append(a)
        if tag == "script":
            self.scripts += 1
        for key in ("href", "src"):
            v = a.get(key)
            if v and not (v.startswith("data:") or v.startswith("#")):
                self.external.append(v)
        if "id" in a:
            self.by_id[a["id"]] = {"tag": tag, "attrs": a, "text": ""}
            self._open.append((tag, a["id"]))

    def handle_endtag(self, tag):
        if self._open and self._open[-1][0] == tag:
            self._open.pop()

    def handle_data(self, data):
        for _, ident in self._open:
            self.by_id[ident]["text"] += data


@pytest.fixture(scope="module")
def page(default_report):
    path, _ = default_report
    return _Page(path.read_text(encoding="utf-8"))


def _cells(html, row_id):
    """Text of the cells of the table row with ``row_id``."""
    row = re.search(rf'<tr id="{re.escape(row_id)}"[^>]*>(.*?)</tr>', html, re.S).group(1)
    return [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)]


def test_every_check_of_verify_json_with_its_value(default_report, page):
    path, verify = default_report
    html = path.read_text(encoding="utf-8")
    assert verify["checks"], "verify.json holds checks"
    for check in verify["checks"]:
        row = page.by_id[f"check-{check['name']}"]
        assert row["tag"] == "tr"
        assert float(row["attrs"]["data-value"]) == check["value"]  # repr round-trips exactly
        assert row["attrs"]["data-passed"] == ("true" if check["passed"] else "false")
        name, result, value, limit, where = _cells(html, f"check-{check['name']}")
        assert name == check["name"] and result == ("pass" if check["passed"] else "FAIL")
        assert value == f"{check['value']:.6g}"
        assert limit.replace("&lt;", "<").replace("&gt;", ">") == check["limit"]
        for key, v in check["where"].items():
            assert f"{key} {format_value(v)}" in where
    assert len([k for k in page.by_id if k.startswith("check-")]) == len(verify["checks"])
    assert page.by_id["verdict"]["text"] == ("all checks pass" if verify["passed"] else "FAILED")


def test_identity_matches_the_generated_map(default_report, page):
    side = json.loads((MAPS / "thesis_van.json").read_text())
    header = (MAPS / "thesis_van.h").read_text()
    epk = re.search(r'#define THESIS_VAN_EPK "([^"]+)"', header).group(1)
    assert page.by_id["map-name"]["text"] == side["name"] == "thesis_van"
    assert page.by_id["map-hash"]["text"] == side["hash"]
    assert page.by_id["map-tool-version"]["text"] == side["tool_version"]
    assert page.by_id["map-epk"]["text"] == epk


def test_design_section_is_calib_design(default_report, capsys):
    path, _ = default_report
    html = path.read_text(encoding="utf-8")
    assert main(["design"]) == 0
    printed = capsys.readouterr().out
    table = re.search(r'<table id="design-table">(.*?)</table>', html, re.S).group(1)
    rows = re.findall(r"<tr><th>(.*?)</th><td[^>]*>(.*?)</td></tr>", table, re.S)
    assert len(rows) == len(printed.strip().splitlines())
    for (label, text), line in zip(rows, printed.strip().splitlines()):
        label, text = htmllib.unescape(label), htmllib.unescape(text)
        assert line.startswith(label) and line.endswith(text) and line[len(label):-len(text) or None].strip() == ""


def test_config_table_every_key_with_unit(default_report, page):
    flat = flat_config(load_config().resolved())
    for key, value in flat.items():
        row = page.by_id[f"config-{key}"]
        assert "differs" not in row["attrs"].get("class", "")  # the built-in map: nothing differs
        assert format_value(value) in row["text"]
        assert re.sub(r"\^", "", CONFIG_UNITS[key]) in row["text"]


def test_self_contained_images_decodable(page):
    assert page.scripts == 0 and page.external == []
    assert len(page.images) >= 20
    for img in page.images:
        assert img["src"].startswith("data:image/png;base64,") and img["alt"]
        data = base64.b64decode(img["src"].split(",", 1)[1], validate=True)
        assert data.startswith(b"\x89PNG\r\n\x1a\n")


def test_robustness_section_has_radius_maps_and_the_batch(default_report):
    path, verify = default_report
    html = path.read_text(encoding="utf-8")
    section = re.search(r'<section id="robustness">(.*?)</section>', html, re.S).group(1)
    alts = re.findall(r'<img src="data:image/png;base64,[^"]+" alt="([^"]+)"', section)
    assert len(alts) == 3
    assert alts[0].startswith("eMPC: worst") and alts[1].startswith("LQR: worst") and alts[2].startswith("Batch")
    assert f"{verify['simulation']['n_vehicles']} vehicles drawn from it" in section


def test_report_byte_identical_on_a_second_run(default_report, tmp_path):
    path, _ = default_report
    assert main(["report", str(MAPS / "thesis_van.json"), "-o", str(tmp_path)]) == 0
    assert (tmp_path / "report.html").read_bytes() == path.read_bytes()


def test_changed_config_values_are_highlighted(tmp_path, capsys):
    data = yaml.safe_load(default_config_text())
    data["controller"]["R"] = 0.02
    data["grid"]["mass"] = [1650.0, 2400.0, 3150.0]
    data["grid"]["gear_ratio"] = [6.5, 8.658, 12.0]
    cfg = tmp_path / "van.yaml"
    cfg.write_text(yaml.safe_dump(data))
    assert main(["sweep", str(cfg), "-o", str(tmp_path / "m")]) == 0
    assert main(["report", str(tmp_path / "m" / "thesis_van.json"), "--scenario", "tip_in_80", "--vehicles", "2",
                 "-o", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "report.html").read_text(encoding="utf-8")
    p = _Page(html)
    differing = {k[len("config-"):] for k, v in p.by_id.items()
                 if k.startswith("config-") and "differs" in v["attrs"].get("class", "")}
    assert differing == {"controller.R", "grid.mass", "grid.gear_ratio"}
    key, value, unit, default = _cells(html, "config-controller.R")
    assert (value, default) == ("0.02", "0.01")
    assert _cells(html, "config-vehicle.k")[3] == ""  # the default is only shown where it differs
    assert "3 values differ" in html


def test_failed_check_exit_1_page_written_with_the_failure(tmp_path, capsys):
    data = yaml.safe_load(default_config_text())
    data["grid"]["mass"] = [1650.0, 2400.0, 3150.0]
    data["grid"]["gear_ratio"] = [6.5, 8.658, 12.0]
    data["verification"]["max_settling_time"] = 0.05  # no controller settles a tip-in that fast
    cfg = tmp_path / "van.yaml"
    cfg.write_text(yaml.safe_dump(data))
    # the release gate fails it too: written only as unverified
    assert main(["sweep", str(cfg), "-o", str(tmp_path / "m")]) == 1
    assert main(["sweep", str(cfg), "-o", str(tmp_path / "m"), "--allow-unstable"]) == 0
    assert "THESIS_VAN_VERIFIED 0u" in (tmp_path / "m" / "thesis_van.h").read_text()
    capsys.readouterr()
    code = main(["report", str(tmp_path / "m" / "thesis_van.json"), "--scenario", "tip_in_80", "--vehicles", "1",
                 "-o", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 1 and "sim_settling_time" in err and "report written" in err
    p = _Page((tmp_path / "r" / "report.html").read_text(encoding="utf-8"))
    assert p.by_id["check-sim_settling_time"]["attrs"]["data-passed"] == "false"
    assert p.by_id["check-grid_stability_empc"]["attrs"]["data-passed"] == "true"
    assert p.by_id["verdict"]["text"] == "FAILED"


@pytest.fixture()
def outdir(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.html").write_text("previous")
    return out


@pytest.mark.parametrize("make_source, message", [
    (lambda d: d / "missing.json", "no such file"),
    (lambda d: d / "van.yaml", "van.yaml: no such file"),
    (lambda d: _write(d / "van.yaml", "vehicle: {k: 9000}\n"), "van.yaml: a vehicle config; calib report takes MAP.json"),
    (lambda d: _tampered(d), "hash mismatch"),
    (lambda d: _write(d / "bad.json", "{not json"), "not a readable map sidecar"),
])
def test_bad_map_one_line_exit_2_outdir_untouched(capsys, tmp_path, outdir, make_source, message):
    code, _, err = run_cli(capsys, "report", make_source(tmp_path), "-o", outdir)
    assert code == 2 and message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in outdir.iterdir()) == ["report.html"]
    assert (outdir / "report.html").read_text() == "previous"


def test_bad_scenario_and_outdir(capsys, tmp_path, outdir):
    code, _, err = run_cli(capsys, "report", MAPS / "thesis_van.json", "--scenario", tmp_path / "nope.yaml", "-o", outdir)
    assert code == 2 and "nope.yaml" in err
    assert (outdir / "report.html").read_text() == "previous"
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run_cli(capsys, "report", MAPS / "thesis_van.json", "-o", f)
    assert code == 2 and "not a directory" in err
    code, _, err = run_cli(capsys, "report", MAPS / "thesis_van.json", "--vehicles", "0", "-o", outdir)
    assert code == 2 and "--vehicles" in err
    assert (outdir / "report.html").read_text() == "previous"


def test_unwritable_outdir_fails_before_the_simulations(capsys, monkeypatch, tmp_path):
    """-o under a regular file cannot be created, also for root: exit 2, one line naming the folder,
    before the verification simulations (replaced by a failure here) or anything else is run."""
    import errno
    import os

    import firmware_sim.evaluation.map_checks as map_checks

    def must_not_run(*args, **kwargs):
        raise AssertionError("the verification ran before the output folder was checked")

    monkeypatch.setattr(map_checks, "verification", must_not_run)
    blocked = _write(tmp_path / "file", "x")
    code, out, err = run_cli(capsys, "report", MAPS / "thesis_van.json", "-o", blocked / "out")
    assert code == 2 and out == "" and "Traceback" not in err
    assert err == (f"calib: error: {blocked / 'out'}: cannot write report.html ({os.strerror(errno.ENOTDIR)}); "
                   "nothing written\n")
    assert [p.name for p in tmp_path.iterdir()] == ["file"] and blocked.read_text() == "x"


def _write(path, text):
    path.write_text(text)
    return path


def _tampered(d):
    side = json.loads((MAPS / "thesis_van.json").read_text())
    side["K"][0][0][0] *= 1.01
    return _write(d / "tampered.json", json.dumps(side))


# ---- the pieces, over their whole input space --------------------------------------------

def test_every_config_key_has_a_unit():
    assert set(flat_config(load_config().resolved())) == set(CONFIG_UNITS)


_LEAF = st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False),
                  st.text(max_size=5), st.none(), st.lists(st.floats(allow_nan=False), max_size=3))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_config_differences_are_exactly_the_changed_keys(data):
    """Invariant: the highlighted keys are those whose value changed, whatever the values."""
    ref = load_config().resolved()
    keys = sorted(flat_config(ref))
    changed = data.draw(st.sets(st.sampled_from(keys), max_size=8))
    new = json.loads(json.dumps(ref))
    really = set()
    for key in changed:
        value = data.draw(_LEAF)
        section, _, name = key.rpartition(".")
        node = new[section] if section else new
        if value != node[name]:
            really.add(key)
        node[name] = value
    assert config_differences(new, ref) == really
    assert config_differences(ref, ref) == set()


@given(st.text(max_size=40))
def test_unit_html_escapes_and_only_adds_sup(unit):
    out = str(unit_html(unit))
    plain = re.sub(r"</?sup>", "", out)
    assert "<" not in plain.replace("&lt;", "") and ">" not in plain.replace("&gt;", "")
    assert htmllib.unescape(plain) == re.sub(r"\^([-0-9.]+)", r"\1", unit)


@pytest.mark.parametrize("value, text", [(0.0, "0"), (-0.0, "-0"), (5e-324, "4.94066e-324"), (1e300, "1e+300"),
                                         (float("inf"), "inf"), (3, "3"), (True, "true"), (None, "-"),
                                         ([1.5, 2], "[1.5, 2]"), ({"start": 1.0}, "{start: 1}"), ("x", "x")])
def test_format_value_edges(value, text):
    assert format_value(value) == text


def test_dcm_imported_map_lists_the_changed_cells(discrepant_report):
    """A map whose sidecar records a DCM import (``verification.dcm_import``, written by
    ``calib import-dcm``) gets a section with every changed cell; x1.5 of a negative gain
    is +50 % (``(new - old) / old``), under a column label that says so."""
    html = discrepant_report["path"].read_text(encoding="utf-8")
    p = _Page(html)
    old, new = discrepant_report["old"], discrepant_report["new"]
    assert old < 0 and new == pytest.approx(1.5 * old, rel=1e-6)
    assert p.by_id["dcm-parent"]["text"] == "ab" * 32
    assert htmllib.unescape(p.by_id["dcm-rel-label"]["text"]) == "relative change (new \u2212 old) / old"
    rows = re.findall(r'<tr class="dcm-change">(.*?)</tr>', html, re.S)
    assert len(rows) == 1
    cells = [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", rows[0], re.S)]
    assert cells == ["thesis_van_K0", "2400", "12", "1, 2", f"{old:.6g}", f"{new:.6g}", "+50 %"]
    assert 'href="#dcm"' in html and "edited.dcm" in html


def test_checks_at_import_with_limit_and_result(discrepant_report):
    """Every recorded import check with its value, the map's limit (today's check of that name, or the
    record's own) and the value judged against it; a check today's run does not have says so."""
    html = discrepant_report["path"].read_text(encoding="utf-8")
    today = {}
    for row_id in re.findall(r'<tr id="(check-[^"]+)"', html):
        name, _, _, limit, _ = _cells(html, row_id)
        today[name] = htmllib.unescape(limit)
    expected = {"grid_stability_empc": ("pass", "0.91", today["grid_stability_empc"]),
                "filter_pole": ("pass", "-0.5", "in (-1, 1)"),
                "sim_lash_impact_ratio": ("FAIL", "0.45", "<= 0.05"),  # the map's limit is 0.05
                "sim_settling_time": ("pass", "0.5", "<= 1 s"),
                "sim_retired_check": ("-", "1", "not among today's checks")}
    assert set(expected) == set(DISCREPANT_IMPORT_CHECKS)
    assert today["sim_lash_impact_ratio"] == "<= 0.05" and today["grid_stability_empc"].startswith("< ")
    table = re.search(r'<table id="dcm-checks">(.*?)</table>', html, re.S).group(1)
    assert re.findall(r"<th>(.*?)</th>", table) == ["check", "result", "value at import", "limit"]
    assert re.findall(r'<tr id="dcm-check-([^"]+)"', table) == list(DISCREPANT_IMPORT_CHECKS)
    for name, (result, value, limit) in expected.items():
        cells = [htmllib.unescape(c) for c in _cells(html, f"dcm-check-{name}")]
        assert cells == [name, result, value, limit], name


def test_discrepant_map_one_verdict_and_the_discrepancy_named(discrepant_report):
    """Recorded as verified (sidecar and header macro) but failing today's checks: the page gives
    today's verdict once and names the discrepancy, with no row that contradicts it."""
    html = discrepant_report["path"].read_text(encoding="utf-8")
    p = _Page(html)
    assert discrepant_report["code"] == 1 and "sim_lash_impact_ratio" in discrepant_report["err"]
    assert discrepant_report["verified_macro"] == "THESIS_VAN_VERIFIED 1u"
    failed = [k[len("check-"):] for k, v in p.by_id.items()
              if k.startswith("check-") and v["attrs"].get("data-passed") == "false"]
    assert "sim_lash_impact_ratio" in failed
    assert html.count('class="verdict ') == 1 and p.by_id["verdict"]["text"] == "FAILED"
    assert p.by_id["verdict-detail"]["text"] == (f"{len(failed)} of {len([k for k in p.by_id if k.startswith('check-')])} "
                                                 f"checks of calib verify fail{'s' if len(failed) == 1 else ''}: "
                                                 + ", ".join(failed))
    assert htmllib.unescape(p.by_id["discrepancy"]["text"]) == (
        f"Discrepancy: recorded as verified by calib import-dcm ({discrepant_report['verified_macro']}), "
        f"fails today's checks: {', '.join(failed)}.")
    assert htmllib.unescape(p.by_id["recorded-verdict"]["text"]) == (
        f"verified by calib import-dcm (sidecar verification.passed true, {discrepant_report['verified_macro']}); "
        f"DISCREPANCY: fails today's checks: {', '.join(failed)}")
    assert "written as verified" not in html and "agree" not in p.by_id["recorded-verdict"]["text"]


def test_built_in_map_one_verdict_recorded_and_today_agree(default_report, page):
    path, verify = default_report
    html = path.read_text(encoding="utf-8")
    macro = re.search(r"#define (THESIS_VAN_VERIFIED \w+)", (MAPS / "thesis_van.h").read_text()).group(1)
    assert verify["passed"] and macro == "THESIS_VAN_VERIFIED 1u"
    assert html.count('class="verdict ') == 1 and page.by_id["verdict"]["text"] == "all checks pass"
    assert page.by_id["verdict-detail"]["text"] == f"all {len(verify['checks'])} checks of calib verify pass"
    assert htmllib.unescape(page.by_id["recorded-verdict"]["text"]) == (
        f"verified by calib sweep (sidecar verification.passed true, {macro}); today's checks agree")
    assert "discrepancy" not in page.by_id and "written as verified" not in html


@pytest.mark.parametrize("recorded, today_failed, text, discrepancy", [
    ({"passed": True}, [], "verified by calib sweep (sidecar verification.passed true, VAN_VERIFIED 1u)", None),
    ({"passed": True}, ["sim_lash_impact_ratio"], "verified by calib sweep (sidecar verification.passed true, VAN_VERIFIED 1u)",
     "recorded as verified by calib sweep (VAN_VERIFIED 1u), fails today's checks: sim_lash_impact_ratio"),
    ({"passed": True, "dcm_import": {}}, ["a_check", "b_check"],
     "verified by calib import-dcm (sidecar verification.passed true, VAN_VERIFIED 1u)",
     "recorded as verified by calib import-dcm (VAN_VERIFIED 1u), fails today's checks: a_check, b_check"),
    ({"passed": False, "allow_unstable": True}, [],
     "not verified by calib sweep --allow-unstable (sidecar verification.passed false, VAN_VERIFIED 0u)",
     "recorded as not verified by calib sweep --allow-unstable (VAN_VERIFIED 0u), passes today's checks"),
    ({"passed": False, "allow_unstable": True}, ["filter_pole"],
     "not verified by calib sweep --allow-unstable (sidecar verification.passed false, VAN_VERIFIED 0u)", None),
])
def test_recorded_verdict_against_todays(recorded, today_failed, text, discrepancy):
    """Over every combination of recorded and today's verdict, whatever the check names."""
    checks = [{"name": n, "passed": n not in today_failed} for n in ["grid_stability_empc", *today_failed]]
    v = verdict({"passed": not today_failed, "checks": checks}, recorded, "van")
    assert v["passed"] is (not today_failed) and v["failed"] == today_failed
    assert v["recorded"] == text and v["discrepancy"] == discrepancy and v["agrees"] is (discrepancy is None)


@pytest.mark.parametrize("old, new, text", [(-104.0, -156.0, "+50 %"), (104.0, 156.0, "+50 %"), (-2.0, -1.0, "-50 %"),
                                            (-2.0, 2.0, "-200 %"), (0.0, 3.0, "n/a (old = 0)"), (None, 1.0, "-"),
                                            (1.0, 1.25, "+25 %")])
def test_relative_change_is_signed_new_minus_old_over_old(old, new, text):
    assert relative_change(old, new) == text


@pytest.mark.parametrize("value, limit, holds", [
    (0.5, "< 0.999", True), (0.999, "< 0.999", False), (1.0, "<= 1 s", True), (60.5, "<= 60 %", False),
    (2, "<= 2", True), (-0.5, "in (-1, 1)", True), (1.0, "in (-1, 1)", False), (-1.5, "in (-1, 1)", False),
    (None, "< 0.999", False), (float("inf"), "<= 1 s", False), (float("nan"), "< 1", False), (0.5, "finite", None),
    (3e-7, "<= 1e-6", True)])
def test_limit_holds_every_form_of_limit(value, limit, holds):
    assert limit_holds(value, limit) is holds


def test_limit_holds_agrees_with_verify(default_report):
    """The limit texts judged by the report give calib verify's own results (its checks are the oracle)."""
    _, verify = default_report
    for check in verify["checks"]:
        assert limit_holds(check["value"], check["limit"]) is check["passed"], check["name"]


def test_every_controller_in_the_comparison_and_the_figures(default_report, tmp_path):
    """Every controller ``calib simulate`` runs, empc_lash included, has a column of the comparison table
    (the empc_lash one equal to ``calib simulate --controller empc_lash``) and is drawn in every response and
    traversal figure (its colour's pixels, not only the caption)."""
    import io

    from matplotlib.colors import to_rgb
    from PIL import Image

    from calib_cli.simulate_cmd import CHOICES
    from firmware_sim.outputs.run_files import CONTROLLER_COLORS

    path, _ = default_report
    html = path.read_text(encoding="utf-8")
    assert "empc_lash" in CHOICES
    table = re.search(r'<table id="comparison">(.*?)</table>', html, re.S).group(1)
    rows = re.findall(r"<tr>(.*?)</tr>", table, re.S)
    assert re.findall(r"<th>(.*?)</th>", rows[0]) == ["event", "metric", "unit", *CHOICES]
    assert main(["simulate", "--controller", "empc_lash", "--no-plots", "-o", str(tmp_path / "s")]) == 0
    oracle = json.loads((tmp_path / "s" / "metrics.json").read_text())["empc_lash"]
    column = CHOICES.index("empc_lash")
    seen = set()
    for row in rows[1:]:
        cells = [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", row, re.S)]
        assert len(cells) == 3 + len(CHOICES)
        event, metric = cells[:2]
        assert cells[3 + column] == format_value(oracle[event][metric]), (event, metric)
        seen.add((event, metric))
    assert seen == {(e, m) for e, per in oracle.items() for m in per}
    section = re.search(r'<section id="responses">(.*?)</section>', html, re.S).group(1)
    figures = re.findall(r'<img src="data:image/png;base64,([^"]+)" alt="([^"]+)"', section)
    traversals = [alt for _, alt in figures if "backlash traversal" in alt]
    assert len(figures) == 4 + 2  # three events and the whole run; the two events that traverse the gap
    assert [a.split(": ")[0] for a in traversals] == ["thesis, event tip_out", "thesis, event tip_in_200"]
    lash = tuple(round(255 * x) for x in to_rgb(CONTROLLER_COLORS["empc_lash"]))
    for data, alt in figures:
        assert ", ".join(CHOICES) in alt
        with Image.open(io.BytesIO(base64.b64decode(data))) as im:
            colours = im.convert("RGB").getcolors(maxcolors=1 << 22)
        drawn = sum(n for n, c in colours if max(abs(a - b) for a, b in zip(c, lash)) <= 3)
        assert drawn > 500, (alt, drawn)  # more than the legend's line: the curves


def test_lash_robust_check_in_the_robustness_section(default_report, page):
    """verify.json ``simulation.lash`` (calib verify's own run, the oracle): every worst case with its
    check, result, limit, event, vehicle and backlash factor."""
    path, verify = default_report
    html = path.read_text(encoding="utf-8")
    lash = verify["simulation"]["lash"]
    section = re.search(r'<section id="robustness">(.*?)</section>', html, re.S).group(1)
    assert 'id="lash-robust"' in section and lash["controller"] == "empc_lash"
    assert "empc_lash" in page.by_id["lash-robust"]["text"]
    facts = dict(re.findall(r'<tr><th class="mono">(.*?)</th><td class="mono">(.*?)</td></tr>',
                            re.search(r'<table id="lash-facts">(.*?)</table>', section, re.S).group(1)))
    assert facts["events"] == ", ".join(lash["events"]) and facts["alpha_factors"] == "0.8, 1.2"
    assert facts["sensors"] == "ideal, realistic" and facts["box_corners"] == "16"
    assert facts["points"].count(" kg / ") == len(lash["points"]) == 5  # the grid's four corners and the nominal point
    names = [c["name"] for c in verify["checks"] if c["name"].startswith("sim_lash_")]
    assert names == list(LASH_CHECKS) and len(re.findall(r'<tr id="lash-', section)) == len(names)
    alpha = load_config().vehicle.alpha
    for name in names:
        entry, check = lash[name], next(c for c in verify["checks"] if c["name"] == name)
        assert check["value"] == pytest.approx(entry["value"]) and check["where"]["event"] == entry["event"]
        cells = [htmllib.unescape(c) for c in _cells(html, f"lash-{name}")]
        check_name, result, value, limit, event, sensors, vehicle, backlash, per = cells
        assert (check_name, result, limit) == (name, "pass" if check["passed"] else "FAIL", check["limit"])
        assert (value, event, sensors) == (format_value(entry["value"]), entry["event"], entry["sensors"])
        assert f"mass {format_value(entry['mass'])} kg" in vehicle and f"gear {format_value(entry['gear_ratio'])}" in vehicle
        assert f"k {format_value(entry['k'])} N m/rad" in vehicle and f"c {format_value(entry['c'])} N m s/rad" in vehicle
        factor = entry["alpha"] / alpha
        assert abs(factor - entry["alpha_factor"]) < 1e-9
        assert backlash == f"alpha {format_value(entry['alpha'])} rad = {format_value(factor)} x the map's 0.05 rad"
        for s_name, w in entry["by_sensors"].items():
            assert f"{s_name}: {format_value(w['value'])}" in per
    assert "sim_lash_impact_ratio" in {c["name"] for c in verify["checks"]}


def test_map_without_dcm_import_has_no_dcm_section(page):
    assert "dcm" not in page.by_id and "dcm-changes" not in page.by_id


def test_report_of_a_map_imported_from_an_edited_dcm(tmp_path):
    """End to end: one cell of the exported DCM times 1.5, ``calib import-dcm``, then the report lists that cell
    (+50 %, the gain is negative) and every check import-dcm recorded, each passed against today's limit."""
    import numpy as np

    lines, inside, edited = [], False, None
    for line in (MAPS / "thesis_van.dcm").read_text().splitlines():
        w = line.split()
        if w and w[0] == "GRUPPENKENNFELD":
            inside = w[1] == "thesis_van_K0"
        if inside and edited is None and w and w[0] == "WERT":
            edited = float(np.float32(float(w[1]) * 1.5))
            line = "   WERT " + " ".join([repr(edited)] + w[2:])
        lines.append(line)
    dcm = tmp_path / "edited.dcm"
    dcm.write_text("\n".join(lines) + "\n")
    assert main(["import-dcm", str(dcm), "--map", str(MAPS / "thesis_van.json"), "--scenario", "tip_in_80",
                 "--vehicles", "1", "-o", str(tmp_path / "new")]) == 0
    assert main(["report", str(tmp_path / "new" / "thesis_van.json"), "--scenario", "tip_in_80", "--vehicles", "1",
                 "-o", str(tmp_path / "r")]) == 0
    html = (tmp_path / "r" / "report.html").read_text(encoding="utf-8")
    side = json.loads((MAPS / "thesis_van.json").read_text())
    rows = re.findall(r'<tr class="dcm-change">(.*?)</tr>', html, re.S)
    assert len(rows) == 1
    cells = [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", rows[0], re.S)]
    old = float(np.float32(side["K"][0][0][0]))
    assert old < 0
    assert cells == ["thesis_van_K0", format_value(side["axes"]["mass"][0]),
                     format_value(side["axes"]["gear_ratio"][0]), "0, 0", f"{old:.6g}", f"{edited:.6g}", "+50 %"]
    assert _Page(html).by_id["dcm-parent"]["text"] == side["hash"]
    recorded = json.loads((tmp_path / "new" / "thesis_van.json").read_text())["verification"]["dcm_import"]["checks"]
    assert recorded and re.findall(r'<tr id="dcm-check-([^"]+)"', html) == list(recorded)
    for name, value in recorded.items():
        today_limit = _cells(html, f"check-{name}")[3]
        assert _cells(html, f"dcm-check-{name}") == [name, "pass", format_value(value), today_limit]
