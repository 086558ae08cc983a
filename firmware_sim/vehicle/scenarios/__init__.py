"""The built-in scenarios, one YAML file each (read by :func:`firmware_sim.vehicle.scenario.load_scenario`).

Their names are here, apart from the loader, so the command line can list
them without importing the loader's validation (pydantic, numpy).
"""

__all__ = ["BUILTIN_SCENARIOS"]

#: Names of the built-in scenarios (``<name>.yaml`` in this package).
BUILTIN_SCENARIOS = ("thesis", "tip_in_80", "tip_out", "tip_in_200", "tip_in_limit", "lash_light_low",
                     "lash_light_high", "lash_heavy_low", "lash_heavy_high", "lash_slow_ramp", "lash_creep",
                     "lash_reversals", "lash_regen_drive", "identify")
