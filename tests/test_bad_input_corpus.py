"""Bad input, one table of cases: configs, scenarios, sidecars, DCM files, CLI arguments.

For every case: exit 2, one stderr line per problem (``calib: error: ...``)
naming the field, flag or file, no traceback, nothing on stdout, and the
output directory byte-for-byte as it was (it holds an earlier run and a
user's file). Plus a fuzzer: any value at any config path gives exit 0, 1
or 2 and one-line messages, never an internal error.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from calib.config import default_config_text
from conftest import run_cli, set_path
from codegen.files import write_files_atomic

REPO = Path(__file__).resolve().parents[1]
SIDECAR = json.loads((REPO / "maps" / "thesis_van.json").read_text())
DCM_TEXT = (REPO / "maps" / "thesis_van.dcm").read_text()
DEFAULT = yaml.safe_load(default_config_text())

SCENARIO = """name: s
duration: 3.0
events:
  - {name: a, time: 1.0, request: 80.0}
"""


def _edited_sidecar():
    side = copy.deepcopy(SIDECAR)
    side["K"][0][0][0] *= 2
    return json.dumps(side)


def _dcm_without(block):
    i = DCM_TEXT.index(block)
    return DCM_TEXT[:i] + DCM_TEXT[DCM_TEXT.index("END", i) + 4:]


def _sidecar_without(*keys):
    side = {k: v for k, v in SIDECAR.items() if k not in keys}
    return json.dumps(side)


# (id, argv with {OUT} {CFG} {SC} {SIDE} {DIR} placeholders, files {placeholder: text}, fields, lines)
# ``fields``: each must appear in some error line; ``lines``: how many problems.
CFG, SC, SIDE, DCM = "{CFG}", "{SC}", "{SIDE}", "{DCM}"
A2L, CSV, JSON, DIST = "{A2L}", "{CSV}", "{JSON}", "{DIST}"
A2L_TEXT = (REPO / "maps" / "thesis_van.a2l").read_text()
CSV_TEXT = "t [s],request [N m]\n0,10\n0.0025,10\n"
VERIFY_JSON = json.dumps({"passed": True, "checks": [], "map_hash": SIDECAR["hash"]})
DIST_TEXT = "parameters:\n  mass: {dist: uniform, low: 1600, high: 2000}\n"
TAKES_MAP = "takes CONFIG (a vehicle config YAML) or MAP.json (a map sidecar written by calib sweep or calib import-dcm)"
SWEEP = ["sweep", CFG, "-o", "{OUT}"]
SIM = ["simulate", "--scenario", SC, "--controller", "ff", "--no-plots", "-o", "{OUT}"]
VERIFY = ["verify", SIDE, "-o", "{OUT}"]
VERIFY_DCM = ["verify", DCM, "--map", SIDE, "-o", "{OUT}"]
IMPORT_DCM = ["import-dcm", DCM, "--map", SIDE, "-o", "{OUT}"]
MAP = {SIDE: json.dumps(SIDECAR)}
CASES = [
    # --- configs
    ("cfg-negative", SWEEP, {CFG: "vehicle: {k: -1}"}, ["vehicle.k: Input should be greater than 0"], 1),
    ("cfg-string-number", SWEEP, {CFG: "vehicle: {J_m: abc}"}, ["vehicle.J_m: Input should be a valid number"], 1),
    ("cfg-bool-number", SWEEP, {CFG: "vehicle: {k: true}"}, ["vehicle.k:"], 1),
    ("cfg-nan", SWEEP, {CFG: "vehicle: {c: .nan}"}, ["vehicle.c: Input should be a finite number"], 1),
    ("cfg-inf", SWEEP, {CFG: "vehicle: {alpha: .inf}"}, ["vehicle.alpha: Input should be a finite number"], 1),
    ("cfg-unknown-key", SWEEP, {CFG: "vehicle: {colour: red}"}, ["vehicle.colour: unknown key"], 1),
    ("cfg-unknown-section", SWEEP, {CFG: "wheels: 4"}, ["wheels: unknown key"], 1),
    ("cfg-section-not-mapping", SWEEP, {CFG: "vehicle: 3"}, ["vehicle: Input should be a valid dictionary"], 1),
    ("cfg-Np-zero", SWEEP, {CFG: "controller: {Np: 0}"}, ["controller.Np:"], 1),
    ("cfg-Nc-above-Np", SWEEP, {CFG: "controller: {Nc: 31}"}, ["controller.Nc: must not exceed controller.Np"], 1),
    ("cfg-Q-shape", SWEEP, {CFG: "controller: {Q: [[1, 0]]}"}, ["controller.Q: must be a 2x2 matrix"], 1),
    ("cfg-Q-twist-zero", SWEEP, {CFG: "controller: {Q: [[0, 0], [0, 1]]}"}, ["controller.Q: twist weight"], 1),
    ("cfg-Q-asymmetric", SWEEP, {CFG: "controller: {Q: [[1, 2], [0, 1]]}"}, ["controller.Q: must be symmetric"], 1),
    ("cfg-R-zero", SWEEP, {CFG: "controller: {R: 0}"}, ["controller.R:"], 1),
    ("cfg-ts-coarse", SWEEP, {CFG: "controller: {ts: 0.5}"}, ["controller.ts:", "samples per shuffle period"], 1),
    ("cfg-ts-tiny", SWEEP, {CFG: "controller: {ts: 1.0e-300}"}, ["controller.ts:", "rounding"], 1),
    ("cfg-ts-zero", SWEEP, {CFG: "controller: {ts: 0}"}, ["controller.ts: Input should be greater than 0"], 1),
    ("cfg-pole-outside", SWEEP, {CFG: "observer: {poles: [1.2, 0.5]}"}, ["observer.poles: ", "unit circle"], 1),
    ("cfg-pole-type", SWEEP, {CFG: "observer: {poles: [0.5, x]}"}, ["observer.poles[1]: Input should be a valid number"], 1),
    ("cfg-damping", SWEEP, {CFG: "observer: {damping: 2}"}, ["observer.damping:"], 1),
    ("cfg-grid-count", SWEEP, {CFG: "grid: {mass: {start: 1650, stop: 3150, count: 1}}"}, ["grid.mass.count:"], 1),
    ("cfg-grid-order", SWEEP, {CFG: "grid: {mass: [2000, 1900]}"}, ["grid.mass: breakpoints must be strictly"], 1),
    ("cfg-grid-range", SWEEP, {CFG: "grid: {gear_ratio: {start: 9, stop: 8, count: 3}}"}, ["grid.gear_ratio.stop:"], 1),
    ("cfg-grid-huge", SWEEP, {CFG: "grid: {mass: {start: 1650, stop: 3150, count: 10000}, "
                                    "gear_ratio: {start: 6.5, stop: 12, count: 10000}}"},
     ["grid.mass, grid.gear_ratio", "--allow-large"], 2),
    ("cfg-grid-light", SWEEP, {CFG: "grid: {mass: [100, 3000]}\nvehicle: {wheel_radius: 0.5}"}, ["grid.mass:", "J_w"], 1),
    ("cfg-motor-order", SWEEP, {CFG: "motor: {torque_min: 10, torque_max: -10}"}, ["motor.torque_max:"], 1),
    ("cfg-grade", SWEEP, {CFG: "road_load: {grade: 2}"}, ["road_load.grade:"], 1),
    ("cfg-margin-zero", SWEEP, {CFG: "verification: {stability_margin: 0}"}, ["verification.stability_margin:"], 1),
    ("cfg-reserved-name", SWEEP, {CFG: "name: aj_map"}, ["name: must not start with 'aj_'"], 1),
    ("cfg-colliding-name", SWEEP, {CFG: "name: verify"}, ["name: would write verify.json"], 1),
    ("cfg-bad-name", SWEEP, {CFG: "name: 1van"}, ["name: must be a C identifier"], 1),
    ("cfg-duplicate-key", SWEEP, {CFG: "vehicle:\n  k: 10556\n  k: 20000\n"},
     ["vehicle.k: duplicate key at line 3 (first at line 2)"], 1),
    ("cfg-yaml-syntax", SWEEP, {CFG: "vehicle: {k: 1\n"}, ["YAML syntax error at line"], 1),
    ("cfg-top-list", SWEEP, {CFG: "- 1\n- 2\n"}, ["top level must be a mapping"], 1),
    ("cfg-top-scalar", SWEEP, {CFG: "8000\n"}, ["top level must be a mapping of keys, got int"], 1),
    ("cfg-many", SWEEP, {CFG: "vehicle: {k: -1, J_m: abc}\nmotor: {torque_max: .nan}\n"},
     ["vehicle.k:", "vehicle.J_m:", "motor.torque_max:"], 3),
    ("cfg-huge-value", SWEEP, {CFG: "name: " + "x" * 200000}, ["name: ", "..."], 1),
    ("cfg-missing-file", ["sweep", "{DIR}/nope.yaml", "-o", "{OUT}"], {}, ["nope.yaml: no such file"], 1),
    ("cfg-is-directory", ["sweep", "{DIR}", "-o", "{OUT}"], {}, ["is a directory"], 1),
    ("cfg-design", ["design", CFG], {CFG: "vehicle: {k: -1}\ncontroller: {Nc: 0}"},
     ["vehicle.k:", "controller.Nc:"], 2),
    ("cfg-simulate", ["simulate", CFG, "-o", "{OUT}"], {CFG: "feedforward: {K_ff: 0}"}, ["feedforward.K_ff:"], 1),
    ("cfg-verify", ["verify", CFG, "-o", "{OUT}"], {CFG: "verification: {sample_vehicles: 0}"},
     ["verification.sample_vehicles:"], 1),
    # --- scenarios
    ("sc-type", SIM, {SC: SCENARIO.replace("duration: 3.0", "duration: abc")}, ["duration: Input should be a valid number"], 1),
    ("sc-negative", SIM, {SC: SCENARIO.replace("duration: 3.0", "duration: -3")}, ["duration: Input should be greater"], 1),
    ("sc-nan", SIM, {SC: SCENARIO.replace("request: 80.0", "request: .nan")}, ["events[0].request:"], 1),
    ("sc-late-event", SIM, {SC: SCENARIO.replace("time: 1.0", "time: 5.0")}, ["does not end before duration"], 1),
    ("sc-order", SIM, {SC: SCENARIO + "  - {name: b, time: 0.5, request: 0.0}\n"}, ["strictly increasing"], 1),
    ("sc-event-name", SIM, {SC: SCENARIO.replace("name: a,", "name: 'a b',")}, ["events[0].name:"], 1),
    ("sc-unknown-key", SIM, {SC: SCENARIO + "colour: red\n"}, ["colour: unknown key"], 1),
    ("sc-no-events", SIM, {SC: SCENARIO.split("events:")[0] + "events: []\n"}, ["at least one event"], 1),
    ("sc-duplicate", SIM, {SC: SCENARIO + "duration: 4\n"}, ["duration: duplicate key at line 5 (first at line 2)"], 1),
    ("sc-off-grid", SIM, {SC: SCENARIO + "mass: 9000\n"}, ["mass: 9000 kg is outside the map's grid"], 1),
    ("sc-missing", ["simulate", "--scenario", "{DIR}/nope.yaml", "-o", "{OUT}"], {}, ["no such scenario file"], 1),
    ("sc-verify-off-grid", ["verify", SIDE, "--scenario", SC, "-o", "{OUT}"],
     {SIDE: json.dumps(SIDECAR), SC: SCENARIO + "gear_ratio: 20\n"}, ["gear_ratio: 20 is outside"], 1),
    # --- sidecars
    ("side-edited", VERIFY, {SIDE: _edited_sidecar()}, ["content hash mismatch"], 1),
    ("side-not-json", VERIFY, {SIDE: "{not json"}, ["not a readable map sidecar"], 1),
    ("side-list", VERIFY, {SIDE: "[1, 2]"}, ["not a map sidecar (top level is not an object)"], 1),
    ("side-missing-keys", VERIFY, {SIDE: _sidecar_without("K", "gamma")}, ["missing K, gamma"], 1),
    ("side-nan", VERIFY, {SIDE: json.dumps(SIDECAR).replace('"gamma": [[', '"gamma": [[NaN, ', 1)},
     ["not a readable map sidecar"], 1),
    ("side-missing-file", ["verify", "{DIR}/nope.json", "-o", "{OUT}"], {}, ["nope.json: no such file"], 1),
    ("side-report", ["report", SIDE, "-o", "{OUT}"], {SIDE: _edited_sidecar()}, ["content hash mismatch"], 1),
    # --- the wrong kind of file: one line saying what it is and what the command takes
    ("kind-sim-dcm", ["simulate", DCM, "--no-plots", "-o", "{OUT}"], {DCM: DCM_TEXT},
     ["a.dcm: a DCM or CDFX calibration data file", "calib simulate " + TAKES_MAP], 1),
    ("kind-sim-a2l", ["simulate", A2L, "-o", "{OUT}"], {A2L: A2L_TEXT}, ["map.a2l: an A2L description", TAKES_MAP], 1),
    ("kind-sim-csv", ["simulate", CSV, "-o", "{OUT}"], {CSV: CSV_TEXT}, ["t.csv: a CSV table", TAKES_MAP], 1),
    ("kind-sim-json", ["simulate", JSON, "-o", "{OUT}"], {JSON: VERIFY_JSON},
     ["other.json: JSON that is neither a vehicle config nor a map sidecar (top-level keys: checks, map_hash, passed)",
      TAKES_MAP], 1),
    ("kind-sim-scenario", ["simulate", SC, "-o", "{OUT}"], {SC: SCENARIO},
     ["scenario.yaml: a scenario file (commands take it with --scenario FILE)", TAKES_MAP], 1),
    ("kind-sim-large", ["simulate", SIDE, "--allow-large", "-o", "{OUT}"], MAP,
     ["--allow-large: only applies to a CONFIG"], 1),
    ("kind-design-dcm", ["design", DCM], {DCM: DCM_TEXT}, ["a.dcm: a DCM or CDFX calibration data file", "calib design " + TAKES_MAP], 1),
    ("kind-design-a2l", ["design", A2L], {A2L: A2L_TEXT}, ["map.a2l: an A2L description", TAKES_MAP], 1),
    ("kind-design-csv", ["design", CSV], {CSV: CSV_TEXT}, ["t.csv: a CSV table", TAKES_MAP], 1),
    ("kind-design-json", ["design", JSON], {JSON: VERIFY_JSON}, ["other.json: JSON that is neither", TAKES_MAP], 1),
    ("kind-design-scenario", ["design", SC], {SC: SCENARIO}, ["scenario.yaml: a scenario file", TAKES_MAP], 1),
    ("kind-design-distribution", ["design", DIST], {DIST: DIST_TEXT},
     ["dist.yaml: a parameter distribution file (calib campaign takes it with --distribution FILE)"], 1),
    ("kind-design-directory", ["design", "{DIR}"], {}, ["is a directory", TAKES_MAP], 1),
    ("kind-sweep-sidecar", ["sweep", SIDE, "-o", "{OUT}"], MAP,
     ["map.json: a map sidecar; calib sweep takes CONFIG (a vehicle config YAML)"], 1),
    ("kind-verify-a2l", ["verify", A2L, "-o", "{OUT}"], {A2L: A2L_TEXT},
     ["map.a2l: an A2L description", "calib verify takes CONFIG", "or EDITED.dcm or EDITED.cdfx (with --map MAP.json)"], 1),
    ("kind-report-config", ["report", CFG, "-o", "{OUT}"], {CFG: "vehicle: {k: 9000}\n"},
     ["vehicle.yaml: a vehicle config; calib report takes MAP.json"], 1),
    ("kind-campaign-dcm", ["campaign", DCM, "--vehicles", "2", "-o", "{OUT}"], {DCM: DCM_TEXT},
     ["a.dcm: a DCM or CDFX calibration data file", "calib campaign " + TAKES_MAP], 1),
    ("kind-import-map-config", ["import-dcm", DCM, "--map", CFG, "-o", "{OUT}"], {DCM: DCM_TEXT, CFG: "name: x\n"},
     ["vehicle.yaml: a vehicle config; calib import-dcm EDITED.dcm --map takes MAP.json"], 1),
    ("kind-import-source-sidecar", ["import-dcm", SIDE, "--map", SIDE, "-o", "{OUT}"], MAP,
     ["map.json: a map sidecar; calib import-dcm takes EDITED.dcm"], 1),
    # --- DCM files (calib verify EDITED.dcm --map, calib import-dcm)
    ("dcm-not-dcm", VERIFY_DCM, {**MAP, DCM: "hello\n"}, ["a.dcm:1: hello: expected 'KONSERVIERUNG_FORMAT 2.0'"], 1),
    ("dcm-not-number", VERIFY_DCM, {**MAP, DCM: DCM_TEXT.replace("WERT -250", "WERT abc", 1)},
     ["FESTWERT thesis_van_torque_min: 'abc' is not a number"], 1),
    ("dcm-sample-time", IMPORT_DCM, {**MAP, DCM: DCM_TEXT.replace("WERT 0.00999999978", "WERT 0.02", 1)},
     ["FESTWERT thesis_van_ts: the sample time cannot be edited"], 1),
    ("dcm-missing-block", VERIFY_DCM, {**MAP, DCM: _dcm_without("FESTWERT thesis_van_K_ff")},
     ["FESTWERT thesis_van_K_ff: missing"], 1),
    ("dcm-no-end", VERIFY_DCM, {**MAP, DCM: DCM_TEXT.replace("WERT 60\nEND\n", "WERT 60\n", 1)},
     ["block FESTWERT thesis_van_K_ff (line ", "missing END before line "], 1),
    ("dcm-truncated", IMPORT_DCM, {**MAP, DCM: DCM_TEXT[:DCM_TEXT.rindex("END")]}, ["no END before the end"], 1),
    ("dcm-no-map", ["verify", DCM, "-o", "{OUT}"], {DCM: DCM_TEXT}, ["--map:"], 1),
    ("dcm-edited-map", IMPORT_DCM, {SIDE: _edited_sidecar(), DCM: DCM_TEXT}, ["content hash mismatch"], 1),
    ("dcm-missing-file", ["import-dcm", "{DIR}/nope.dcm", "--map", SIDE, "-o", "{OUT}"], MAP, ["nope.dcm: no such file"], 1),
    # --- CLI arguments
    ("arg-precision", ["simulate", "--precision", "double", "-o", "{OUT}"], {}, ["--precision double:"], 1),
    ("arg-impc-c", ["simulate", "--controller", "impc", "--engine", "c", "-o", "{OUT}"], {}, ["--controller impc:"], 1),
    ("arg-plot-format", ["sweep", "--plot-format", "svg", "-o", "{OUT}"], {}, ["--plot-format:"], 1),
    ("arg-vehicles", ["verify", SIDE, "--vehicles", "0", "-o", "{OUT}"], {SIDE: json.dumps(SIDECAR)}, ["--vehicles:"], 1),
    ("arg-mass-range", ["design", "--mass", "1e9"], {}, ["--mass: 1e+09 kg is outside"], 1),
    ("arg-mass-nan", ["design", "--mass", "nan"], {}, ["--mass: must be a finite number"], 1),
    ("arg-gear-inf", ["design", "--gear", "inf"], {}, ["--gear: must be a finite number"], 1),
    ("arg-type", ["design", "--mass", "heavy"], {}, ["--mass: invalid float value"], 1),
    ("arg-unknown-flag", ["sweep", "--fast", "-o", "{OUT}"], {}, ["unrecognized arguments: --fast"], 1),
    ("arg-bad-choice", ["simulate", "--engine", "fpga", "-o", "{OUT}"], {}, ["--engine: invalid choice"], 1),
    ("arg-missing-output", ["simulate"], {}, ["-o/--output"], 1),
    ("arg-init-exists", ["init", CFG], {CFG: "vehicle: {k: 9000}\n"}, ["exists; nothing written"], 1),
]
assert len(CASES) >= 40


def _materialise(argv, files, tmp: Path, out: Path):
    paths = {CFG: tmp / "vehicle.yaml", SC: tmp / "scenario.yaml", SIDE: tmp / "map.json", DCM: tmp / "a.dcm",
             A2L: tmp / "map.a2l", CSV: tmp / "t.csv", JSON: tmp / "other.json", DIST: tmp / "dist.yaml"}
    for key, text in files.items():
        paths[key].write_text(text)
    subst = {**{k: str(v) for k, v in paths.items()}, "{OUT}": str(out), "{DIR}": str(tmp)}
    return [subst.get(a, a.replace("{DIR}", str(tmp))) for a in argv]


def _snapshot(folder: Path):
    return sorted((p.name, p.read_bytes()) for p in folder.iterdir())


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input(case, tmp_path, capsys):
    name, argv, files, fields, n_lines = case
    out = tmp_path / "out"
    write_files_atomic(out, {"metrics.json": b"{}\n", "ff.csv": b"t\n"}, run="simulate")
    write_files_atomic(out, {"thesis_van.h": b"/* an earlier map */\n"}, run="sweep thesis_van")
    (out / "user-notes.txt").write_text("the user's own file")
    before = _snapshot(out)
    code, stdout, err = run_cli(capsys, *_materialise(argv, files, tmp_path, out))
    lines = err.strip().splitlines()
    assert code == 2, err
    assert stdout == ""
    assert "Traceback" not in err
    assert len(lines) == n_lines and all(line.startswith("calib: error: ") for line in lines), err
    for field in fields:
        assert any(field in line for line in lines), (field, err)
    assert _snapshot(out) == before


# --- fuzzing: any value at any config path -----------------------------------------

def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))


PATHS = [p for p in _paths(DEFAULT) if p] + [("vehicle", "extra"), ("grid", "mass", "count"), ("controller", "Q", 0)]
EDGE_FLOATS = [0.0, -0.0, 5e-324, -5e-324, 1e-300, 1e300, 1.7976931348623157e308, float("nan"), float("inf"),
               -float("inf"), 1e-6, 1 - 1e-16, 0.999999, 1.000001, 10000.0, 10001.0]
VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.sampled_from(EDGE_FLOATS),
              st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20)),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=8,
)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.sampled_from(PATHS), VALUES), min_size=1, max_size=3),
       overlay=st.booleans())
def test_fuzzed_configs_never_crash(changes, overlay, tmp_path, capsys):
    """Invariant: any value at any config path (full file or overlay) gives
    exit 0, 1 or 2, one ``calib: ...`` line per problem, never an internal error."""
    data = copy.deepcopy(DEFAULT) if not overlay else {}
    for path, value in changes:
        data = set_path(data, path, value, create=True)
    cfg = tmp_path / "fuzz.yaml"
    cfg.write_text(yaml.safe_dump(data, allow_unicode=True))
    code, stdout, err = run_cli(capsys, "design", "--json", cfg)
    assert code in (0, 1, 2), err
    assert "Traceback" not in err and "internal error" not in err
    if code == 2:
        assert stdout == "" and err and all(line.startswith("calib: error: ") for line in err.strip().splitlines())
    else:
        assert json.loads(stdout)["stable"] is (code == 0)
