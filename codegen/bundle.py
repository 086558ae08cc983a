"""The firmware bundle: everything an integrator compiles, in one folder.

The loop sources are passed in (they live with ``firmware_sim``, whose build
helper compiles the same files); this module adds the build descriptions and
the integration example, rendered from ``templates/`` like the maps.
"""

from __future__ import annotations

from codegen.render import environment

__all__ = ["BUNDLE_TEMPLATES", "LOOP_FILES", "render_bundle"]

#: Loop sources copied into every bundle, as shipped.
LOOP_FILES = ("aj_loop.c", "aj_loop.h", "aj_map.h")
#: (template, output file name).
BUNDLE_TEMPLATES = (
    ("aj_bundle.mk.j2", "aj_bundle.mk"),
    ("CMakeLists.txt.j2", "CMakeLists.txt"),
    ("aj_example.c.j2", "aj_example.c"),
)


def render_bundle(map_files: dict[str, bytes], loop_sources: dict[str, bytes], config: dict,
                  tool_version: str, required_flags, warning_flags) -> dict[str, bytes]:
    """The map files plus loop sources, build files and example, by file name.

    Parameters
    ----------
    map_files : dict
        From :func:`codegen.render.render_map` (``aj_record.h``, ``<name>.h``,
        ``<name>.c``, ``<name>.json``, ...).
    loop_sources : dict
        :data:`LOOP_FILES` as shipped (``firmware_sim.ecu.build.c_sources``).
    config : dict
        The map's resolved config (plain): ``name`` and the nominal
        ``vehicle.mass_nominal`` (kg) and ``vehicle.gear_ratio`` (-) the
        example runs at.
    tool_version : str
    required_flags, warning_flags : sequence of str
        Compiler flags every build needs, and the warnings the sources are
        kept clean under; written into ``aj_bundle.mk`` and ``CMakeLists.txt``.

    Returns
    -------
    dict
        File name -> bytes, deterministic for the same arguments.
    """
    missing = [f for f in LOOP_FILES if f not in loop_sources]
    if missing:
        raise ValueError(f"loop sources missing: {', '.join(missing)}")
    name = config["name"]
    context = {
        "name": name,
        "NAME": name.upper(),
        "tool_version": tool_version,
        "required": list(required_flags),
        "warnings": list(warning_flags),
        "mass_nominal": float(config["vehicle"]["mass_nominal"]),
        "gear_ratio": float(config["vehicle"]["gear_ratio"]),
    }
    env = environment()
    files = dict(map_files)
    files.update({f: loop_sources[f] for f in LOOP_FILES})
    for template, out in BUNDLE_TEMPLATES:
        files[out] = env.get_template(template).render(**context).encode("utf-8")
    return files
