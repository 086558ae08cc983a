"""The calibration release report: one self-contained HTML page per map.

Everything the page shows is passed in as data (the map dataset, the
checks of ``calib verify``, the design rows of ``calib design``, metrics,
rendered figures); this module only lays it out, through the Jinja2
template ``templates/report.html.j2``. Images are embedded as ``data:`` URIs,
there is no script and no external resource, and nothing depends on the
time or place of the run: the same inputs give the same bytes.
"""

from __future__ import annotations

import base64
import math
import re
from dataclasses import dataclass
from typing import Any

import jinja2
from markupsafe import Markup, escape

from calib.config_units import CONFIG_UNITS, config_differences, flat_config
from calib.map_dataset import MapDataset
from codegen.render import _template_dir

__all__ = ["Figure", "ReportInputs", "render_report", "data_uri", "unit_html", "format_value", "limit_holds",
           "verdict", "relative_change"]

TEMPLATE = "report.html.j2"

_MIME = {"png": "image/png", "svg": "image/svg+xml"}

#: Units of the keys of a check's ``where`` (the operating point or vehicle of the worst case).
WHERE_UNITS = {"mass": "kg", "gear_ratio": "", "k": "N m/rad", "c": "N m s/rad", "mass_error": "",
               "stiffness_error": "", "damping_error": "", "event": "", "alpha": "rad"}


@dataclass(frozen=True)
class Figure:
    """One embedded image.

    Attributes
    ----------
    caption : str
    data : bytes
        PNG (or SVG) file content.
    fmt : str
        ``"png"`` or ``"svg"``.
    """

    caption: str
    data: bytes
    fmt: str = "png"

    @property
    def src(self) -> str:
        return data_uri(self.data, self.fmt)


@dataclass
class ReportInputs:
    """What the page shows.

    Attributes
    ----------
    sidecar : dict
        The map sidecar (``name``, ``hash``, ``tool_version``, ``config``,
        ``axes``, ``verification``).
    source : str
        File name of the sidecar (no directory: the page must not depend on
        where it was read from).
    reference_config : dict
        The built-in default, resolved: values that differ are highlighted.
    design_rows : list of (str, str)
        ``calib design`` at the nominal point, as it prints them.
    verify : dict
        The ``verify.json`` content of ``calib verify`` on this map.
    gain_figures : list of (str, Figure, Figure)
        Per table: title, heatmap, lines vs mass.
    robust_figures : list of Figure
    scenario : str
        Scenario name.
    events : list of dict
        ``name``, ``time`` (s), ``request`` (N m) of each scenario event.
    metrics : dict
        ``{controller: {event: {metric: value}}}``.
    metric_units : dict
        Metric -> unit.
    response_figures : list of Figure
        Per event and of the whole run: every controller of ``metrics``.
    traversal_figures : list of Figure
        Per event after which the gap opens: the backlash traversal of every controller.
    epk : str
        The map's EPK version string (``<name>_epk`` in its ``.c``).
    abi_version : int
        Loop ABI version in that string.
    """

    dataset: MapDataset
    source: str
    reference_config: dict
    design_rows: list
    verify: dict
    gain_figures: list
    robust_figures: list
    scenario: str
    events: list
    metrics: dict
    metric_units: dict
    response_figures: list
    traversal_figures: list
    epk: str
    abi_version: int


def data_uri(data: bytes, fmt: str = "png") -> str:
    """``data:<mime>;base64,...`` of an image file."""
    return f"data:{_MIME[fmt]};base64,{base64.b64encode(data).decode('ascii')}"


def unit_html(unit: str) -> Markup:
    """A unit in the ``^`` notation of :data:`~calib.config_units.CONFIG_UNITS` as HTML:
    ``m/s^2`` -> ``m/s<sup>2</sup>``."""
    parts = re.split(r"\^([-0-9.]+)", str(unit))
    out = Markup("")
    for k, part in enumerate(parts):
        out += Markup("<sup>%s</sup>") % part if k % 2 else escape(part)
    return out


def format_value(v: Any) -> str:
    """A config or metric value for a reader: numbers to 6 significant digits, lists bracketed."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.6g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {format_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(format_value(x) for x in v) + "]"
    return str(v)


def _where(where: dict) -> str:
    parts = []
    for k, v in where.items():
        unit = WHERE_UNITS.get(k, "")
        parts.append(f"{k} {format_value(v)}" + (f" {unit}" if unit else ""))
    return ", ".join(parts)


def _config_rows(resolved: dict, reference: dict, approach: dict | None = None) -> list[dict]:
    """The config table; ``approach`` (the sidecar's ``verification.lash_approach``)
    marks ``lash.approach_scale`` as ``auto``, resolved by the gate to its number."""
    differs = config_differences(resolved, reference)
    ref = flat_config(reference)
    rows = []
    for key, value in flat_config(resolved).items():
        section, _, name = key.rpartition(".")
        shown = format_value(value)
        if key == "lash.approach_scale" and approach is not None:
            # Chosen by the gate from auto: what the config said is auto, the number is its result.
            shown = f"auto (x {format_value(value)})"
            differs = (differs - {key}) | ({key} if ref.get(key) != "auto" else set())
        rows.append({"key": key, "section": section, "name": name, "value": shown,
                     "unit": CONFIG_UNITS.get(key, ""), "differs": key in differs,
                     "default": format_value(ref[key]) if key in ref else "(not in the default)"})
    return rows


def _check_rows(verify: dict) -> list[dict]:
    return [{"name": c["name"], "passed": c["passed"], "value": format_value(c["value"]),
             "raw": repr(c["value"]) if c["value"] is not None else "null", "limit": c["limit"],
             "where": _where(c["where"])} for c in verify["checks"]]


def _metric_rows(metrics: dict, units: dict) -> tuple[list[str], list[dict]]:
    """Comparison rows: every (event, metric) any controller has, in first-seen order; one value per
    controller (``-`` where a controller has no such metric)."""
    controllers = list(metrics)
    keys = {}
    for c in controllers:
        for ev, per_metric in metrics[c].items():
            for m in per_metric:
                keys.setdefault((ev, m), None)
    rows = [{"event": ev, "metric": m, "unit": units.get(m, ""),
             "values": [format_value(metrics[c].get(ev, {}).get(m)) for c in controllers]} for ev, m in keys]
    return controllers, rows


def verdict(verify: dict, recorded: dict, name: str) -> dict:
    """Today's verdict (this run of the ``calib verify`` checks) and the map's recorded one.

    ``recorded`` is the sidecar's ``verification`` object: ``passed`` is what
    ``calib sweep`` (or ``calib import-dcm``, when it holds ``dcm_import``)
    wrote, the same value as the ``<NAME>_VERIFIED`` macro of the header.

    Returns
    -------
    dict
        ``passed`` and ``detail`` (today), ``failed`` (names), ``recorded``
        (text), ``agrees``; ``differs`` (how today differs from the record)
        and ``discrepancy`` (the whole sentence), None when both agree.
    """
    failed = [c["name"] for c in verify["checks"] if not c["passed"]]
    n = len(verify["checks"])
    today = bool(verify["passed"]) and not failed
    rec = bool(recorded.get("passed"))
    writer = "calib import-dcm" if isinstance(recorded.get("dcm_import"), dict) else "calib sweep"
    if not rec and recorded.get("allow_unstable"):
        writer += " --allow-unstable"
    macro = f"{name.upper()}_VERIFIED {1 if rec else 0}u"
    recorded_text = (f"{'verified' if rec else 'not verified'} by {writer} "
                     f"(sidecar verification.passed {'true' if rec else 'false'}, {macro})")
    if today:
        detail = f"all {n} checks of calib verify pass"
    else:
        verb = "fails" if len(failed) == 1 else "fail"
        detail = f"{len(failed)} of {n} checks of calib verify {verb}: {', '.join(failed)}"
    differs = None
    if rec and not today:
        differs = f"fails today's checks: {', '.join(failed)}"
    elif not rec and today:
        differs = "passes today's checks"
    discrepancy = None if differs is None else \
        f"recorded as {'verified' if rec else 'not verified'} by {writer} ({macro}), {differs}"
    return {"passed": today, "detail": detail, "failed": failed, "recorded": recorded_text,
            "agrees": differs is None, "differs": differs, "discrepancy": discrepancy}


_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"


def limit_holds(value, limit: str):
    """Whether ``value`` meets a check's ``limit`` text, as :mod:`calib.acceptance` writes it:
    ``"< B"``, ``"<= B"`` (a unit may follow) or ``"in (A, B)"`` (open interval).

    Returns
    -------
    bool or None
        None when the text is none of these forms; a missing or non-finite
        value fails.
    """
    text = str(limit).strip()
    upper = re.fullmatch(rf"(<=|<)\s*({_NUMBER})(?:\s.*)?", text)
    interval = re.fullmatch(rf"in \(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)", text)
    if upper is None and interval is None:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        return False
    if upper is not None:
        bound = float(upper.group(2))
        return value <= bound if upper.group(1) == "<=" else value < bound
    return float(interval.group(1)) < value < float(interval.group(2))


def relative_change(old, new) -> str:
    """``(new - old) / old`` as text (``+50 %`` for a x1.5 edit, whatever the sign of ``old``);
    ``n/a (old = 0)`` when ``old`` is 0, ``-`` when a value is missing."""
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (old, new)):
        return "-"
    if old == 0:
        return "n/a (old = 0)"
    return f"{100 * (new - old) / old:+.3g} %"


def _import_checks(recorded: dict, verify: dict) -> list[dict]:
    """Rows of the checks recorded at import: value, limit and result.

    A recorded entry is a value (what ``calib import-dcm`` writes) or a dict
    with ``value`` and optionally ``limit`` and ``passed``. A missing limit is
    today's limit of the check of that name (the map's own config sets it);
    a missing result is the recorded value against that limit.
    """
    today = {c["name"]: c for c in verify["checks"]}
    rows = []
    for name, entry in recorded.items():
        entry = entry if isinstance(entry, dict) else {"value": entry}
        value = entry.get("value")
        limit = entry.get("limit", today[name]["limit"] if name in today else None)
        passed = entry.get("passed", None if limit is None else limit_holds(value, limit))
        rows.append({"name": name, "value": format_value(value), "limit": limit or "not among today's checks",
                     "passed": passed, "result": "-" if passed is None else ("pass" if passed else "FAIL")})
    return rows


def _lash_summary(simulation: dict, checks: list, config) -> dict | None:
    """The robust check of the mode-aware controller (``verify.json`` ``simulation.lash``), or None.

    Returns ``facts`` (how the vehicles were drawn: checked points, box
    corners, random draws, backlash factors, sensor settings, events) and
    ``worst`` rows, one per lash check (``sim_lash_*``): its worst case over
    both sensor settings with result and limit (from ``verify.json``
    ``checks``), the event, the sensors, the vehicle against what the map
    assumes, the true backlash as a factor of the map's, and the worst value
    under each sensor setting.
    """
    summary = simulation.get("lash")
    if not isinstance(summary, dict):
        return None
    veh = config.vehicle
    assumed = simulation.get("assumed_mass", veh.mass_nominal)
    by_name = {c["name"]: c for c in checks}
    facts, worst = [], []
    for key, entry in summary.items():
        if not (isinstance(entry, dict) and "value" in entry):
            if key == "points":  # [[mass, gear], ...]
                text = ", ".join(f"{format_value(m)} kg / {format_value(g)}" for m, g in entry)
            elif isinstance(entry, list):
                text = ", ".join(format_value(v) for v in entry)
            else:
                text = format_value(entry)
            facts.append((key, text))
            continue
        check = by_name.get(key)
        vehicle = []
        if isinstance(entry.get("kind"), str):
            vehicle.append(entry["kind"])
        if isinstance(entry.get("mass"), (int, float)):
            vehicle.append(f"mass {format_value(entry['mass'])} kg ({100 * (entry['mass'] / assumed - 1):+.3g} % "
                           f"against the {format_value(assumed)} kg the ECU is told)")
        if isinstance(entry.get("gear_ratio"), (int, float)):
            vehicle.append(f"gear {format_value(entry['gear_ratio'])}")
        for k in ("k", "c"):
            v = entry.get(k)
            if isinstance(v, (int, float)):
                nominal = getattr(veh, k)
                vehicle.append(f"{k} {format_value(v)} {WHERE_UNITS[k]}"
                               + (f" ({100 * (v / nominal - 1):+.3g} %)" if nominal else ""))
        alpha = entry.get("alpha")
        backlash = "-"
        if isinstance(alpha, (int, float)):
            backlash = f"alpha {format_value(alpha)} rad"
            if veh.alpha:
                backlash += f" = {format_value(alpha / veh.alpha)} x the map's {format_value(veh.alpha)} rad"
        per = entry.get("by_sensors") or {}
        sensors = "; ".join(f"{s}: {format_value(w['value']) if isinstance(w, dict) else '-'}"
                            for s, w in per.items())
        worst.append({"key": key, "value": format_value(entry.get("value")), "check": key,
                      "limit": check["limit"] if check else "-", "passed": check["passed"] if check else None,
                      "event": format_value(entry.get("event")), "sensors": format_value(entry.get("sensors")),
                      "vehicle": ", ".join(vehicle) or "-", "backlash": backlash, "by_sensors": sensors or "-"})
    return {"controller": summary.get("controller", "-"), "facts": facts, "worst": worst}


def _dcm_import(verification: dict, verify: dict):
    """The DCM import record of a map made by ``calib import-dcm`` (``verification.dcm_import``), or None.

    Returns ``source``, ``parent_hash``, the re-verification ``checks``
    (rows of :func:`_import_checks`) and ``changes`` rows (table, mass, gear
    ratio, index, old and new float32 value, relative change
    ``(new - old) / old``).
    """
    rec = verification.get("dcm_import")
    if not isinstance(rec, dict):
        return None
    rows = []
    for c in rec.get("changes", []):
        old, new = c.get("old"), c.get("new")
        rows.append({"table": c.get("table"), "mass": format_value(c.get("mass")),
                     "gear_ratio": format_value(c.get("gear_ratio")),
                     "index": ", ".join(str(i) for i in c.get("index", [])) or "scalar",
                     "old": format_value(old), "new": format_value(new), "rel": relative_change(old, new)})
    return {"source": rec.get("source"), "parent_hash": rec.get("parent_hash"),
            "checks": _import_checks(rec.get("checks") or {}, verify), "changes": rows}


def _environment() -> jinja2.Environment:
    folder = _template_dir()
    env = jinja2.Environment(
        loader=jinja2.FunctionLoader(lambda t: folder.joinpath(t).read_text(encoding="utf-8")),
        undefined=jinja2.StrictUndefined,
        autoescape=True,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["unit"] = unit_html
    env.filters["value"] = format_value
    return env


def render_report(inputs: ReportInputs) -> bytes:
    """The page as UTF-8 bytes.

    Parameters
    ----------
    inputs : ReportInputs

    Returns
    -------
    bytes
        ``report.html``: self-contained, deterministic.
    """
    d = inputs.dataset
    controllers, metric_rows = _metric_rows(inputs.metrics, inputs.metric_units)
    config_rows = _config_rows(d.config.resolved(), inputs.reference_config, d.verification.get("lash_approach"))
    context = {
        "name": d.name,
        "hash": d.hash,
        "tool_version": d.tool_version,
        "epk": inputs.epk,
        "abi_version": inputs.abi_version,
        "source": inputs.source,
        "verdict": verdict(inputs.verify, d.verification, d.name),
        "axes": {"mass": d.mass_axis.tolist(), "gear_ratio": d.gear_axis.tolist()},
        "config_rows": config_rows,
        "n_differ": sum(r["differs"] for r in config_rows),
        "design_rows": inputs.design_rows,
        "verify": inputs.verify,
        "checks": _check_rows(inputs.verify),
        "gain_figures": inputs.gain_figures,
        "robust_figures": inputs.robust_figures,
        "lash": _lash_summary(inputs.verify["simulation"], inputs.verify["checks"], d.config),
        "nominal_alpha": d.config.vehicle.alpha,
        "lash_tolerance": d.config.lash.size_tolerance,
        "scenario": inputs.scenario,
        "events": inputs.events,
        "controllers": controllers,
        "metric_rows": metric_rows,
        "response_figures": inputs.response_figures,
        "traversal_figures": inputs.traversal_figures,
        "dcm": _dcm_import(d.verification, inputs.verify),
    }
    return _environment().get_template(TEMPLATE).render(**context).encode("utf-8")
