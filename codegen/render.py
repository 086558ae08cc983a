"""Render a map dataset into C sources and the JSON sidecar.

The list of templates is code, not a glob (as in acados): adding a template
is a reviewed change. The Jinja2 environment is strict (StrictUndefined) and
whitespace-stable (trim_blocks, lstrip_blocks, keep_trailing_newline), so the
same dataset always renders to the same bytes.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import jinja2

from calib.map_dataset import MapDataset
from codegen.a2l import a2l_text, loop_header
from codegen.cdfx import cdfx_text
from codegen.dcm import dcm_text
from codegen.epk import epk_string, loop_abi_version
from codegen.literals import c_double, c_float, c_real
from codegen.law_tables import law_context
from codegen.records import record_layout, table_sets
from codegen.serialize import content_hash, sidecar_text, to_plain

__all__ = ["TEMPLATES", "render_map", "environment"]

#: (template, output file name pattern) - ``{name}`` is the map's name.
TEMPLATES = (
    ("aj_record.h.j2", "aj_record.h"),
    ("map.h.j2", "{name}.h"),
    ("map.c.j2", "{name}.c"),
)


def _template_dir():
    """The installed ``codegen.templates`` package; in a source checkout the
    top-level ``templates/`` beside ``codegen/`` (never the working directory)."""
    try:
        return resources.files("codegen.templates")
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "templates"


def environment() -> jinja2.Environment:
    """The Jinja2 environment over the installed ``templates/``."""
    folder = _template_dir()
    loader = jinja2.FunctionLoader(lambda t: folder.joinpath(t).read_text(encoding="utf-8"))
    env = jinja2.Environment(
        loader=loader,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters["real"] = c_real
    env.filters["f32"] = c_float
    env.filters["f64"] = c_double
    return env


def render_map(dataset: MapDataset, abi_version: int | None = None, law: bool = True) -> dict[str, bytes]:
    """All files of one map, by file name.

    Parameters
    ----------
    dataset : MapDataset
        From :func:`calib.sweep.map_dataset` or :func:`codegen.sidecar.load_sidecar`.
    abi_version : int, optional
        Loop ABI version written into the map and its EPK string (default:
        that of the shipped loop, :func:`codegen.epk.loop_abi_version`).
    law : bool
        Build the optimal feedforward's law of a ``feedforward.kind: optimal`` map into the C
        files (``AJ_FF_LAW``: the loop runs it in place of the rate limiter). False: the C files
        run the rate limiter (the tables, the EPK and the other files are the same).

    Returns
    -------
    dict
        ``{"aj_record.h": ..., "<name>.h": ..., "<name>.c": ..., "<name>.a2l": ..., "<name>.dcm": ..., "<name>.cdfx": ..., "<name>.json": ...}``.

    Raises
    ------
    ValueError
        A NaN or Inf anywhere (named), or a value that overflows float32.
    """
    plain = to_plain(dataset.as_dict())
    digest = content_hash(plain)
    name = plain["name"]
    abi = loop_abi_version() if abi_version is None else int(abi_version)
    context = {
        "abi_version": abi,
        "epk": epk_string(name, digest, plain["tool_version"], abi),
        "name": name,
        "NAME": name.upper(),
        "hash": digest,
        "tool_version": plain["tool_version"],
        "n_mass": len(plain["axes"]["mass"]),
        "n_gear": len(plain["axes"]["gear_ratio"]),
        "axes": plain["axes"],
        "scalars": plain["scalars"],
        "verification": plain["verification"],
        "record": record_layout(),
        "tables": table_sets(dataset),
        "ff_law": law_context(dataset) if law else None,
        "config": plain["config"],
    }
    env = environment()
    files = {}
    for template, pattern in TEMPLATES:
        files[pattern.format(name=name)] = env.get_template(template).render(**context).encode("utf-8")
    files[f"{name}.a2l"] = a2l_text(plain, digest, context["epk"], loop_header()).encode("utf-8")
    files[f"{name}.dcm"] = dcm_text(plain, digest).encode("utf-8")
    files[f"{name}.cdfx"] = cdfx_text(plain, digest).encode("utf-8")
    files[f"{name}.json"] = sidecar_text(plain).encode("utf-8")
    return files
