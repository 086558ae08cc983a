"""CDFX calibration-data files (ASAM CDF 2.0, XML): write a map, parse an edited one.

The same objects and values as the DCM (:mod:`codegen.dcm`), in the XML
exchange format of ASAM CDF 2.0 that INCA, CANape and vCDM read and write:

* root ``MSRSW`` (``CATEGORY CDF20``), one ``SW-SYSTEM`` with one
  ``SW-INSTANCE-TREE`` named after the map;
* ``<name>_mass_axis`` (kg) and ``<name>_gear_axis`` (-) as ``COM_AXIS``
  instances;
* one ``MAP`` instance per table of :data:`codegen.dcm.TABLES`:
  ``SW-ARRAYSIZE`` (mass, gear), the values as one ``VG`` per gear-ratio
  breakpoint (its ``LABEL`` the breakpoint) holding one ``V`` per mass
  breakpoint (as ASAM's example files lay out a MAP: a VG per Y value), and
  two ``SW-AXIS-CONT`` of category ``COM_AXIS`` that
  reference the axis instances (X = mass, then Y = gear ratio);
* one ``VALUE`` instance per scalar of :data:`codegen.dcm.SCALARS`;
* every instance with its unit (``UNIT-DISPLAY-NAME``) and a
  ``SW-CS-HISTORY`` entry: state ``prelimcalibrated``, the map's content hash.

Numbers are the float32 the C tables hold, ``%.9g`` (they read back exactly).
The file is deterministic: no date is written (the content hash says which
map it is). The parser reads the same subset strictly, so an edited file is
refused with the line and element path of its first problem; its result is
the blocks :func:`codegen.dcm_edit.apply_dcm` applies, so a CDFX edit is
checked and re-verified exactly as a DCM edit. ASAM's DTD / XSD is not
needed (nor copied): ``tests/data/cdfx_subset.xsd`` is this project's own
schema of the subset written here.
"""

from __future__ import annotations

import math
import re
from xml.sax.saxutils import escape

from codegen.dcm import (_NUMBER, AXES, LAW_HEADER, SCALARS, TABLES, DcmBlock, DcmError, f32_text, f32_texts, law_tables,
                         table_values)

__all__ = ["CS_STATE", "cdfx_text", "parse_cdfx"]

#: Calibration state of every instance of a generated file (ASAM CDF: the
#: values are a design result, not yet calibrated in the vehicle).
CS_STATE = "prelimcalibrated"
_DOCTYPE = ('<!DOCTYPE MSRSW PUBLIC "-//ASAM//DTD CALIBRATION DATA FORMAT:V2.0.0:LAI:IAI:XML:CDF200.XSD//EN" '
            '"cdf_v2.0.0.sl.dtd">')
_F32_OVERFLOW = 2.0 ** 128 - 2.0 ** 103


def _t(tag, text):
    return f"<{tag}>{escape(str(text))}</{tag}>"


def _history(digest, indent):
    return [f"{indent}<SW-CS-HISTORY>", f"{indent}  <CS-ENTRY>", f"{indent}    {_t('STATE', CS_STATE)}",
            f"{indent}    <REMARK><P>{escape(f'calib, map content hash {digest}')}</P></REMARK>", f"{indent}  </CS-ENTRY>",
            f"{indent}</SW-CS-HISTORY>"]


def cdfx_text(plain: dict, digest: str) -> str:
    """The ``<name>.cdfx`` of a map.

    Parameters
    ----------
    plain : dict
        Map dataset as plain data (:func:`codegen.serialize.to_plain`).
    digest : str
        Its content hash (in every instance's ``CS-ENTRY``).
    """
    name = plain["name"]
    law = law_tables(plain)
    mass, gear = plain["axes"]["mass"], plain["axes"]["gear_ratio"]
    i6, i8, i10, i12 = " " * 6, " " * 8, " " * 10, " " * 12
    out = ['<?xml version="1.0" encoding="UTF-8"?>', _DOCTYPE,
           f"<!-- {name}.cdfx - calibration data of the anti-jerk map {name} (calib {plain['tool_version']}). -->",
           *([f"<!-- {LAW_HEADER} -->"] if law else []),
           # (An XML comment cannot hold two hyphens in a row, so the option is named, not written.)
           f"<!-- Values are the float32 of the C tables (%.9g). Re-verify an edited file with calib verify "
           f"EDITED.cdfx and its map {name}.json (option map) or calib import-dcm. -->",
           "<MSRSW>", f"  {_t('SHORT-NAME', name)}", f"  {_t('CATEGORY', 'CDF20')}", "  <SW-SYSTEMS>",
           "    <SW-SYSTEM>", f"      {_t('SHORT-NAME', name)}", f"{i6}<SW-INSTANCE-SPEC>", f"{i8}<SW-INSTANCE-TREE>",
           f"{i10}{_t('SHORT-NAME', name)}", f"{i10}{_t('CATEGORY', 'NO_VCD')}"]

    def instance(short, long, category, unit, body, axes=()):
        lines = [f"{i10}<SW-INSTANCE>", f"{i12}{_t('SHORT-NAME', short)}", f"{i12}{_t('LONG-NAME', long)}",
                 f"{i12}{_t('CATEGORY', category)}", f"{i12}<SW-VALUE-CONT>", f"{i12}  {_t('UNIT-DISPLAY-NAME', unit)}",
                 *[f"{i12}  {line}" for line in body], f"{i12}</SW-VALUE-CONT>"]
        if axes:
            lines.append(f"{i12}<SW-AXIS-CONTS>")
            for ref, unit_ax in axes:
                lines += [f"{i12}  <SW-AXIS-CONT>", f"{i12}    {_t('CATEGORY', 'COM_AXIS')}",
                          f"{i12}    {_t('UNIT-DISPLAY-NAME', unit_ax)}", f"{i12}    {_t('SW-INSTANCE-REF', ref)}",
                          f"{i12}  </SW-AXIS-CONT>"]
            lines.append(f"{i12}</SW-AXIS-CONTS>")
        return lines + _history(digest, i12) + [f"{i10}</SW-INSTANCE>"]

    def vs(values):
        return "".join(_t("V", t) for t in f32_texts(values))

    for suffix, unit, text in SCALARS:
        out += instance(f"{name}_{suffix}", text, "VALUE", unit,
                        [f"<SW-VALUES-PHYS>{_t('V', f32_text(plain['scalars'][suffix]))}</SW-VALUES-PHYS>"])
    for suffix, key, unit, text in AXES:
        values = plain["axes"][key]
        out += instance(f"{name}_{suffix}", text, "COM_AXIS", unit,
                        [f"<SW-ARRAYSIZE>{_t('V', len(values))}</SW-ARRAYSIZE>",
                         f"<SW-VALUES-PHYS>{vs(values)}</SW-VALUES-PHYS>"])
    for suffix, table, unit, text in [(s, table_values(plain, k, i), u, t) for s, k, i, u, t in TABLES] + law:
        body = [f"<SW-ARRAYSIZE>{_t('V', len(mass))}{_t('V', len(gear))}</SW-ARRAYSIZE>", "<SW-VALUES-PHYS>"]
        # As ASAM's own example files hold a MAP: one VG per Y breakpoint (gear ratio, the
        # second SW-AXIS-CONT), LABEL its value, one V per X breakpoint (mass) in it.
        body += [f"  <VG>{_t('LABEL', f32_text(g))}{vs(table[:, j])}</VG>" for j, g in enumerate(gear)]
        body.append("</SW-VALUES-PHYS>")
        out += instance(f"{name}_{suffix}", text, "MAP", unit, body,
                        axes=((f"{name}_mass_axis", "kg"), (f"{name}_gear_axis", "-")))
    out += [f"{i8}</SW-INSTANCE-TREE>", f"{i6}</SW-INSTANCE-SPEC>", "    </SW-SYSTEM>", "  </SW-SYSTEMS>", "</MSRSW>",
            ""]
    return "\n".join(out)


# ----- reading -----------------------------------------------------------------------------------
class _Element:
    """An XML element with the line of its start tag (what the error messages cite)."""

    __slots__ = ("tag", "line", "text", "children")

    def __init__(self, tag, line):
        # text: a list of chunks while parsing (joined once at the end tag: += on a
        # string would take quadratic time on a long text), then a str.
        self.tag, self.line, self.text, self.children = tag, line, [], []

    def __iter__(self):
        return iter(self.children)


def _parse_xml(text, source):
    """The element tree of ``text`` (str, or bytes decoded as their XML declaration says; expat: no
    external entity or DTD is fetched, and a DOCTYPE that declares entities is refused)."""
    from xml.parsers import expat

    parser = expat.ParserCreate()
    stack, root = [], []

    def start(tag, attrs):
        el = _Element(tag, parser.CurrentLineNumber)
        (stack[-1].children if stack else root).append(el)
        stack.append(el)

    def end(tag):
        el = stack.pop()
        el.text = "".join(el.text)

    def chars(data):
        if stack:
            stack[-1].text.append(data)

    class _Entity(Exception):
        pass

    def entity(name, *_):
        # A calibration file declares no entities: refusing them outright keeps an
        # exponential expansion ("billion laughs") or an external file out of the parser.
        raise _Entity(name)

    parser.StartElementHandler, parser.EndElementHandler, parser.CharacterDataHandler = start, end, chars
    parser.EntityDeclHandler = entity
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    try:
        parser.Parse(text, True)
    except _Entity as exc:
        raise DcmError(f"{source}:{parser.CurrentLineNumber}: DOCTYPE declares the entity {exc.args[0]!r}: a CDFX "
                       "file declares none (not read)") from None
    except expat.ExpatError as exc:
        raise DcmError(f"{source}:{exc.lineno}: not well-formed XML: {expat.ErrorString(exc.code)} "
                       f"(column {exc.offset + 1})") from None
    if not root:
        raise DcmError(f"{source}: no root element")
    return root[0]


def _only(el, tag, path, source, required=True):
    found = [c for c in el if c.tag == tag]
    if len(found) > 1:
        raise DcmError(f"{source}:{found[1].line}: {path}/{tag}: appears {len(found)} times (once expected)")
    if not found:
        if required:
            raise DcmError(f"{source}:{el.line}: {path}: no {tag}")
        return None
    return found[0]


def _text(el, tag, path, source, required=True):
    child = _only(el, tag, path, source, required)
    return None if child is None else (child.text or "").strip()


def _number(el, path, source):
    word = (el.text or "").strip()
    # The DCM's number syntax (ASCII digits): float() would also take "5_5" or other scripts' digits.
    if not _NUMBER.match(word):
        raise DcmError(f"{source}:{el.line}: {path}: {word!r} is not a number")
    v = float(word)
    if not math.isfinite(v) or abs(v) >= _F32_OVERFLOW:
        raise DcmError(f"{source}:{el.line}: {path}: {word} is beyond the float32 range")
    return v


def _vs(el, path, source):
    out = []
    k = 0
    for c in el:
        if c.tag == "V":
            k += 1
            out.append(_number(c, f"{path}/V[{k}]", source))
        elif c.tag != "LABEL":
            raise DcmError(f"{source}:{c.line}: {path}/{c.tag}: unexpected element (V values expected)")
    return out


def _count(el, path, source):
    word = (el.text or "").strip()
    if not re.fullmatch(r"[0-9]+", word) or int(word) < 1:
        raise DcmError(f"{source}:{el.line}: {path}: {word!r} is not a positive integer")
    return int(word)


#: Instance categories a map holds, and the DCM block kind each is applied as.
_CATEGORIES = {"VALUE": "FESTWERT", "COM_AXIS": "STUETZSTELLENVERTEILUNG", "MAP": "GRUPPENKENNFELD"}


def _instance(inst, path, source) -> DcmBlock:
    short = _text(inst, "SHORT-NAME", path, source)
    path = f"{path}({short})"
    category = _text(inst, "CATEGORY", path, source)
    if category not in _CATEGORIES:
        raise DcmError(f"{source}:{inst.line}: {path}: category {category!r} (a map has VALUE, COM_AXIS, MAP)")
    kind = _CATEGORIES[category]
    cont = _only(inst, "SW-VALUE-CONT", path, source)
    cpath = f"{path}/SW-VALUE-CONT"
    block = DcmBlock(kind, short, inst.line)
    block.where = f"{source}:{inst.line}: {category} {short}"
    unit = _text(cont, "UNIT-DISPLAY-NAME", cpath, source, required=False)
    if unit is not None:
        block.units["EINHEIT_X" if kind == "STUETZSTELLENVERTEILUNG" else "EINHEIT_W"] = unit
    phys = _only(cont, "SW-VALUES-PHYS", cpath, source)
    ppath = f"{cpath}/SW-VALUES-PHYS"
    # SW-ARRAYSIZE is optional (some tools' exports leave it out): without it the sizes are
    # what the values hold.
    size_el = _only(cont, "SW-ARRAYSIZE", cpath, source, required=False)
    sizes = None if size_el is None else [_count(v, f"{cpath}/SW-ARRAYSIZE/V[{k + 1}]", source)
                                          for k, v in enumerate(c for c in size_el if c.tag == "V")]
    if kind == "FESTWERT":
        vals = _vs(phys, ppath, source)
        if len(vals) != 1:
            raise DcmError(f"{source}:{phys.line}: {ppath}: {len(vals)} V values (a VALUE has one)")
        block.values = [vals]
    elif kind == "STUETZSTELLENVERTEILUNG":
        block.x = _vs(phys, ppath, source)
        if sizes is not None and sizes != [len(block.x)]:
            raise DcmError(f"{source}:{phys.line}: {ppath}: {len(block.x)} V values, SW-ARRAYSIZE says {sizes}")
        block.nx = len(block.x)
    else:
        groups = [c for c in phys if c.tag == "VG"]
        if sizes is None:
            sizes = [sum(1 for c in groups[0] if c.tag == "V") if groups else 0, len(groups)]
        if len(sizes) != 2:
            raise DcmError(f"{source}:{size_el.line}: {cpath}/SW-ARRAYSIZE: {len(sizes)} sizes (a MAP has 2)")
        block.nx, block.ny = sizes
        if len(groups) != len(list(phys)):
            other = next(c for c in phys if c.tag != "VG")
            raise DcmError(f"{source}:{other.line}: {ppath}/{other.tag}: unexpected element (one VG per mass "
                           "breakpoint expected)")
        # One VG per Y (gear) breakpoint holding one V per X (mass) breakpoint: the rows of
        # the DCM block (ST/Y) as they are.
        if len(groups) != block.ny:
            raise DcmError(f"{source}:{phys.line}: {ppath}: {len(groups)} VG, SW-ARRAYSIZE says {block.ny} "
                           "(one VG per gear-ratio breakpoint, the second axis)")
        rows = []
        for k, vg in enumerate(groups):
            row = _vs(vg, f"{ppath}/VG[{k + 1}]", source)
            if len(row) != block.nx:
                raise DcmError(f"{source}:{vg.line}: {ppath}/VG[{k + 1}]: {len(row)} V values, SW-ARRAYSIZE says "
                               f"{block.nx} (one per mass breakpoint)")
            rows.append(row)
        block.values = rows
        axes = _only(inst, "SW-AXIS-CONTS", path, source)
        conts = [c for c in axes if c.tag == "SW-AXIS-CONT"]
        apath = f"{path}/SW-AXIS-CONTS"
        if len(conts) != 2:
            raise DcmError(f"{source}:{axes.line}: {apath}: {len(conts)} SW-AXIS-CONT (a MAP has 2: mass, gear)")
        refs = []
        for k, cont_ax in enumerate(conts):
            cat = _text(cont_ax, "CATEGORY", f"{apath}/SW-AXIS-CONT[{k + 1}]", source)
            if cat != "COM_AXIS":
                raise DcmError(f"{source}:{cont_ax.line}: {apath}/SW-AXIS-CONT[{k + 1}]: category {cat!r} (the "
                               "map's axes are COM_AXIS references)")
            refs.append(_text(cont_ax, "SW-INSTANCE-REF", f"{apath}/SW-AXIS-CONT[{k + 1}]", source))
        block.refs = {"SSTX": refs[0], "SSTY": refs[1]}
    return block


def _resolve_axes(blocks):
    """Each MAP's breakpoints from the COM_AXIS instances it references (as a DCM block holds them)."""
    for block in blocks.values():
        if block.kind != "GRUPPENKENNFELD":
            continue
        for ref_key, attr in (("SSTX", "x"), ("SSTY", "y")):
            ref = block.refs[ref_key]
            axis = blocks.get(ref)
            if axis is None or axis.kind != "STUETZSTELLENVERTEILUNG":
                raise DcmError(f"{block.where}: SW-INSTANCE-REF {ref!r} is not a COM_AXIS instance of the file")
            setattr(block, attr, list(axis.x))


def parse_cdfx(text: str, source: str = "CDFX") -> dict[str, DcmBlock]:
    """Instances of a CDFX file by name, as the DCM blocks :func:`codegen.dcm_edit.apply_dcm` applies.

    Raises
    ------
    DcmError
        ``SOURCE:LINE: ELEMENT PATH: problem`` for the first problem: not
        well-formed XML, a root other than ``MSRSW`` of category ``CDF20``,
        an instance category a map never holds, a duplicate name, a
        non-numeric or out-of-range value, counts that differ from
        ``SW-ARRAYSIZE``, an axis reference to no ``COM_AXIS`` instance.
    """
    root = _parse_xml(text, source)
    if root.tag != "MSRSW":
        raise DcmError(f"{source}:{root.line}: {root.tag}: the root must be MSRSW (ASAM CDF 2.0)")
    category = _text(root, "CATEGORY", "MSRSW", source)
    if category != "CDF20":
        raise DcmError(f"{source}:{root.line}: MSRSW/CATEGORY: {category!r} (only CDF20 is read)")
    blocks: dict[str, DcmBlock] = {}
    systems = _only(root, "SW-SYSTEMS", "MSRSW", source)
    for s, system in enumerate(c for c in systems if c.tag == "SW-SYSTEM"):
        spath = f"MSRSW/SW-SYSTEMS/SW-SYSTEM[{s + 1}]"
        spec = _only(system, "SW-INSTANCE-SPEC", spath, source, required=False)
        if spec is None:
            continue
        for t, tree in enumerate(c for c in spec if c.tag == "SW-INSTANCE-TREE"):
            tpath = f"{spath}/SW-INSTANCE-SPEC/SW-INSTANCE-TREE[{t + 1}]"
            for k, inst in enumerate(c for c in tree if c.tag == "SW-INSTANCE"):
                block = _instance(inst, f"{tpath}/SW-INSTANCE[{k + 1}]", source)
                if block.name in blocks:
                    raise DcmError(f"{block.where}: defined twice (first on line {blocks[block.name].line})")
                blocks[block.name] = block
    _resolve_axes(blocks)
    return blocks
