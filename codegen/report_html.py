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

__all__ = ["Figure", "ReportInputs", "render_report", "data_uri", "unit_html", "format_value"]

TEMPLATE = "report.html.j2"

_MIME = {"png": "image/png", "svg": "image/svg+xml"}

#: Units of the keys of a check's ``where`` (the operating point or vehicle of the worst case).
WHERE_UNITS = {"mass": "kg", "gear_ratio": "", "k": "N m/rad", "c": "N m s/rad", "mass_error": "",
               "stiffness_error": "", "damping_error": "", "event": ""}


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


def _config_rows(resolved: dict, reference: dict) -> list[dict]:
    differs = config_differences(resolved, reference)
    ref = flat_config(reference)
    rows = []
    for key, value in flat_config(resolved).items():
        section, _, name = key.rpartition(".")
        rows.append({"key": key, "section": section, "name": name, "value": format_value(value),
                     "unit": CONFIG_UNITS.get(key, ""), "differs": key in differs,
                     "default": format_value(ref[key]) if key in ref else "(not in the default)"})
    return rows


def _check_rows(verify: dict) -> list[dict]:
    return [{"name": c["name"], "passed": c["passed"], "value": format_value(c["value"]),
             "raw": repr(c["value"]) if c["value"] is not None else "null", "limit": c["limit"],
             "where": _where(c["where"])} for c in verify["checks"]]


def _metric_rows(metrics: dict, units: dict) -> tuple[list[str], list[dict]]:
    controllers = list(metrics)
    first = metrics[controllers[0]]
    rows = []
    for ev, per_metric in first.items():
        for m in per_metric:
            rows.append({"event": ev, "metric": m, "unit": units.get(m, ""),
                         "values": [format_value(metrics[c][ev][m]) for c in controllers]})
    return controllers, rows


def _dcm_import(verification: dict):
    """The DCM import record of a map made by ``calib import-dcm`` (``verification.dcm_import``), or None.

    Returns ``source``, ``parent_hash``, the re-verification ``checks``
    (name -> value) and ``changes`` rows (table, mass, gear ratio, index,
    old and new float32 value, relative change).
    """
    rec = verification.get("dcm_import")
    if not isinstance(rec, dict):
        return None
    rows = []
    for c in rec.get("changes", []):
        old, new = c.get("old"), c.get("new")
        rel = (new - old) / abs(old) if isinstance(old, (int, float)) and isinstance(new, (int, float)) and old else None
        rows.append({"table": c.get("table"), "mass": format_value(c.get("mass")),
                     "gear_ratio": format_value(c.get("gear_ratio")),
                     "index": ", ".join(str(i) for i in c.get("index", [])) or "scalar",
                     "old": format_value(old), "new": format_value(new),
                     "rel": "-" if rel is None else f"{100 * rel:+.3g} %"})
    return {"source": rec.get("source"), "parent_hash": rec.get("parent_hash"),
            "checks": {k: format_value(v) for k, v in (rec.get("checks") or {}).items()}, "changes": rows}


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
    config_rows = _config_rows(d.config.resolved(), inputs.reference_config)
    context = {
        "name": d.name,
        "hash": d.hash,
        "tool_version": d.tool_version,
        "epk": inputs.epk,
        "abi_version": inputs.abi_version,
        "source": inputs.source,
        "sidecar_verification": d.verification,
        "axes": {"mass": d.mass_axis.tolist(), "gear_ratio": d.gear_axis.tolist()},
        "config_rows": config_rows,
        "n_differ": sum(r["differs"] for r in config_rows),
        "design_rows": inputs.design_rows,
        "verify": inputs.verify,
        "checks": _check_rows(inputs.verify),
        "gain_figures": inputs.gain_figures,
        "robust_figures": inputs.robust_figures,
        "scenario": inputs.scenario,
        "events": inputs.events,
        "controllers": controllers,
        "metric_rows": metric_rows,
        "response_figures": inputs.response_figures,
        "dcm": _dcm_import(d.verification),
    }
    return _environment().get_template(TEMPLATE).render(**context).encode("utf-8")
