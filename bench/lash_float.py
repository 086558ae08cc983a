"""How far the float32 build of empc_lash can be from the double spec, and why.

Each goal scenario runs once in closed loop with the double spec and ideal
sensors; the inputs the ECU saw are recorded and replayed, open loop, into

* the double spec with the same inputs (the reference),
* the double spec with the inputs rounded to float32 (what a float32 ECU
  is handed: no float32 implementation can know its inputs better),
* the float32 C build with those float32 inputs.

Per scenario, the largest motor-torque difference (N m) in the gap and
outside it:

* ``input rounding``: double spec on float32 inputs minus the reference,
  the law's sensitivity to half an ulp of its inputs;
* ``float arithmetic``: float32 C minus the double spec on the same
  float32 inputs, the build's own rounding;
* ``total``: float32 C minus the reference.

In the gap the traversal law's switching curve turns the integrated
relative speed into torque with a slope of about 2e4 N m/rad, so a
rounding of ``omega_m / i`` (half an ulp of about 28 rad/s, 9.5e-7 rad/s),
integrated over a gap phase of 10-40 samples (1e-8 to 1e-7 rad), is
already 2e-4 to 2e-3 N m.

    python bench/lash_float.py [CONFIG]
"""

from __future__ import annotations

import sys
import tempfile

import numpy as np


class _Recorder:
    """An ECU loop that records what it is handed (init and every step)."""

    def __init__(self, loop):
        self.loop, self.steps, self.start = loop, [], None

    def init(self, n, request, mass, gear):
        self.start = tuple(np.array(x, dtype=float).copy() for x in (request, mass, gear))
        return self.loop.init(n, request, mass, gear)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        self.steps.append(tuple(np.array(x, dtype=float).copy() for x in (omega_m, omega_w, request, mass, gear)))
        return self.loop.step(state, omega_m, omega_w, request, mass, gear)

    def __getattr__(self, name):
        return getattr(self.loop, name)


def _f32(x):
    return np.asarray(x, dtype=np.float32).astype(float)


def replay(loop, recorder, float32_inputs):
    """Motor torque (samples, n) and whether the traversal law ran (the spec's mode estimate is the gap), of ``loop``
    on the recorded inputs."""
    cast = _f32 if float32_inputs else (lambda x: x)
    state = loop.init(len(recorder.start[0]), *(cast(x) for x in recorder.start))
    torque, gap = [], []
    for inputs in recorder.steps:
        out, state = loop.step(state, *(cast(x) for x in inputs))
        torque.append(np.array(out.torque, dtype=float))
        # The traversal law ran this sample where the mode estimate after it is the gap.
        mode = getattr(state, "lash_mode", None)
        gap.append(np.zeros(len(torque[-1]), bool) if mode is None else np.asarray(mode) == 0)
    return np.array(torque), np.array(gap)


def measure(config=None, scenarios=None):
    """Rows ``(scenario, input_gap, input_out, arith_gap, arith_out, total)``, N m."""
    from calib.config import load_config
    from codegen.render import render_map
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.c_binding import CLibrary, CLoop
    from firmware_sim.ecu.spec_loop import SpecLoop
    from firmware_sim.evaluation.lash_goals import GOAL_SCENARIOS
    from firmware_sim.evaluation.map_checks import designed_map
    from firmware_sim.vehicle.scenario import load_scenario

    config = load_config(None) if config is None else config
    dataset = designed_map(config)[1]
    tables = dataset.tables("empc_lash")
    lib = CLibrary(render_map(dataset), dataset.name, "float", workdir=tempfile.mkdtemp(prefix="lash_float_"))
    rows = []
    for name in scenarios or GOAL_SCENARIOS:
        sc = load_scenario(name)
        rec = _Recorder(SpecLoop(tables, "empc_lash"))
        simulate(sc, rec, scenario_plant(config, sc))
        ref, gap = replay(SpecLoop(tables, "empc_lash"), rec, False)
        r32, _ = replay(SpecLoop(tables, "empc_lash"), rec, True)
        c32, _ = replay(CLoop(lib, "empc_lash"), rec, True)

        def worst(diff, where):
            return float(np.abs(diff[where]).max()) if where.any() else 0.0

        rows.append((name, worst(r32 - ref, gap), worst(r32 - ref, ~gap), worst(c32 - r32, gap), worst(c32 - r32, ~gap),
                     float(np.abs(c32 - ref).max())))
    return rows


def main(argv=None) -> int:
    from calib.config import load_config

    argv = sys.argv[1:] if argv is None else argv
    rows = measure(load_config(argv[0] if argv else None))
    print("| scenario | input rounding, gap | outside | float arithmetic, gap | outside | total |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, *vals in rows:
        print(f"| {name} | " + " | ".join(f"{v:.2e}" for v in vals) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
