"""``calib sil`` with pyxcp as the XCP master, on 127.0.0.1 only (issue 26).

Each server is the real command (a subprocess), paced in real time so the
master's requests land before the scenario's tip-in; the master is pyxcp,
the real client. The oracle of every response is independent of the
slave: the A2L parsed by pya2ldb, the sidecar's float32 values, and the
Python spec loop re-run with the same page switches at the samples the
server applied them (the double build is bit-identical to it).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pyxcp = pytest.importorskip("pyxcp")

from codegen.sidecar import load_sidecar  # noqa: E402
from firmware_sim.closed_loop.simulate import scenario_plant, simulate  # noqa: E402
from firmware_sim.ecu.spec_loop import SpecLoop  # noqa: E402
from firmware_sim.vehicle.scenario import load_scenario  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SIDECAR = REPO / "maps" / "thesis_van.json"
NAME = "thesis_van"
DURATION = 2.0  # s of tip_in_80: the tip-in is at 1 s


def _scenario():
    sc = load_scenario("tip_in_80")
    return type(sc)(**{**sc.model_dump(), "duration": DURATION})


class Server:
    """``calib sil`` in a subprocess; ``port`` and ``a2l`` once it serves, ``summary()`` after it ended."""

    def __init__(self, outdir: Path, *extra, sidecar: Path = SIDECAR):
        self.outdir = outdir
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "calib_cli.main", "sil", str(sidecar), "--xcp", "127.0.0.1:0", "--scenario",
             "tip_in_80", "--duration", str(DURATION), "--realtime", "--wait", "30", "--linger", "10", "-o",
             str(outdir), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"serving XCP on UDP 127\.0\.0\.1:(\d+); A2L (\S+)", line)
        assert m, line + self.proc.stderr.read()
        self.port, self.a2l = int(m.group(1)), Path(m.group(2))

    def summary(self) -> dict:
        _, err = self.proc.communicate(timeout=60)
        assert self.proc.returncode == 0, err
        return json.loads((self.outdir / "sil.json").read_text())


def _master(port):
    from pyxcp import Master
    from pyxcp.config import create_application_from_config

    app = create_application_from_config({"General": {"disable_error_handling": True},
                                          "Transport": {"Eth": {"host": "127.0.0.1", "port": port,
                                                                "protocol": "UDP"}}},
                                         log_level=logging.WARNING)
    return Master("eth", config=app)


def _objects(a2l: Path) -> dict:
    """name -> (address, object) of every CHARACTERISTIC, AXIS_PTS and MEASUREMENT, by pya2ldb."""
    import pya2l
    import pya2l.model as model

    db = pya2l.import_a2l(str(a2l), in_memory=True)
    out = {c.name: (c.address, c) for c in db.query(model.Characteristic).all()}
    out.update({a.name: (a.address, a) for a in db.query(model.AxisPts).all()})
    out.update({m.name: (m.ecu_address.address, m) for m in db.query(model.Measurement).all()})
    epk = db.query(model.ModPar).one()
    out["__epk__"] = (epk.addr_epk[0].address, epk.epk.identifier)
    return out


def _upload(x, address: int, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = min(240, n - len(out))
        out += x.shortUpload(chunk, address + len(out))
    return out


def _error_code(exc) -> int:
    code = exc.get_error_code()
    return int(getattr(code, "value", code))


def _spec_run(dataset, switches: list[tuple[int, object]]):
    """The Python spec loop run on the scenario with the map switched to ``tables`` at each ``(sample, tables)``
    (what ``aj_set_map`` does with these edits: the state carries over), the loop's outputs of every sample."""

    class Switching:
        controller = "empc"

        def __init__(self):
            self.loop, self.k, self.trace = SpecLoop(dataset.tables("empc")), 0, {"torque": [], "d_ff": [], "u": []}

        def init(self, n, request, mass, gear):
            return self.loop.init(n, request, mass, gear)

        def step(self, state, *inputs):
            for k, tables in switches:
                if k == self.k:
                    self.loop = SpecLoop(tables)
            out, state = self.loop.step(state, *inputs)
            for key in self.trace:
                self.trace[key].append(float(getattr(out, key)[0]))
            self.k += 1
            return out, state

    loop = Switching()
    scenario = _scenario()
    simulate(scenario, loop, scenario_plant(dataset.config, scenario))
    return loop.trace


def test_epk_table_upload_and_refused_writes(tmp_path):
    """The A2L of the running build passes a2ltool --check --strict. CONNECT; GET_ID(EPK) + UPLOAD gives the
    A2L's EPK (another map's A2L is told apart); a whole table uploaded from its A2L address equals the
    sidecar in float32 bit for bit; writes outside the calibration memory (the axes too: not
    calibratable here, so no non-monotonic axis can be downloaded) are ERR_ACCESS_DENIED, on the
    reference page ERR_WRITE_PROTECTED; an unknown command, an upload longer than allowed, a packet
    shorter than its header, a DOWNLOAD before SET_MTA, a DAQ list on a missing event give their error
    packets and the slave keeps serving; GET/SET_CAL_PAGE round-trip."""
    from pyxcp.types import Command, XcpResponseError

    server = Server(tmp_path / "out")
    a2ltool = Path(sys.executable).with_name("a2ltool")
    check = subprocess.run([str(a2ltool), str(server.a2l), "--check", "--strict"], capture_output=True, text=True)
    assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout + check.stderr
    objects = _objects(server.a2l)
    side = json.loads(SIDECAR.read_text())
    with _master(server.port) as x:
        x.connect()
        gid = x.getId(5)
        epk = x.upload(gid.length).decode("ascii")
        epk_address, a2l_epk = objects["__epk__"]
        assert epk == a2l_epk and gid.length == len(a2l_epk)
        assert _upload(x, epk_address, gid.length).decode() == epk  # ADDR_EPK holds it too
        # The served EPK is the map's: the bundle's A2L of this map names it, and the A2L of the same
        # map with one K0 cell changed (another content hash) names another, so a tool detects it.
        from codegen.render import render_map

        ds = load_sidecar(SIDECAR)
        K = np.array(ds.K, dtype=float)
        K[0, 0, 0] *= 1.01
        epk_of = {label: re.search(r'EPK "([^"]+)"', render_map(d)[f"{NAME}.a2l"].decode()).group(1)
                  for label, d in (("same", ds), ("edited", dataclasses.replace(ds, K=K)))}
        assert epk_of["same"] == epk and epk_of["edited"] != epk
        # A whole table, the gear ratio fastest, against the sidecar (float build: float32).
        n_mass, n_gear = len(side["axes"]["mass"]), len(side["axes"]["gear_ratio"])
        for table, values in ((f"{NAME}_K0", np.asarray(side["K"])[..., 0]),
                              (f"{NAME}_lash_rate", np.asarray(side["lash_rate"])),
                              (f"{NAME}_A01", np.asarray(side["A"])[..., 0, 1])):
            address = objects[table][0]
            got = _upload(x, address, 4 * n_mass * n_gear)
            assert got == values.astype("<f4").tobytes(), table
        address = objects[f"{NAME}_mass_axis"][0]
        assert _upload(x, address, 4 * n_mass) == np.asarray(side["axes"]["mass"], "<f4").tobytes()
        # Writes the slave must refuse.
        for address in (epk_address, objects[f"{NAME}_mass_axis"][0], objects["aj_example_out.torque"][0],
                        0x0, 0xFFFFFFF0):
            with pytest.raises(XcpResponseError) as err:
                x.shortDownload(address, 0, b"\x00\x00\x80\x3f")
            assert _error_code(err.value) == 0x24, hex(address)  # ERR_ACCESS_DENIED
        x.setCalPage(0x02, 0, 1)  # XCP access to the reference page
        assert x.getCalPage(0x02, 0) == 1 and x.getCalPage(0x01, 0) == 0
        with pytest.raises(XcpResponseError) as err:
            x.shortDownload(objects[f"{NAME}_K0"][0], 0, b"\x00\x00\x80\x3f")
        assert _error_code(err.value) == 0x23  # ERR_WRITE_PROTECTED
        x.setCalPage(0x02, 0, 0)
        bad = [((Command.PROGRAM_START,), 0x20),  # not a command of a calibration slave: ERR_CMD_UNKNOWN
               ((Command.SHORT_UPLOAD, 248, 0, 0, *objects[f"{NAME}_K0"][0].to_bytes(4, "little")), 0x22),  # too long
               ((Command.SHORT_UPLOAD, 4, 0, 0), 0x21),  # shorter than its header: ERR_CMD_SYNTAX
               ((Command.SET_DAQ_LIST_MODE, 0x10, 0, 0, 7, 0, 1, 0), 0x22)]  # no such list / event
        for request, code in bad:
            with pytest.raises(XcpResponseError) as err:
                x.transport.request(*request)
            assert _error_code(err.value) == code, request
        x.setMta(0)  # a DOWNLOAD before a SET_MTA to calibration memory (the MTA at 0)
        with pytest.raises(XcpResponseError) as err:
            x.download(b"\x00\x00\x80\x3f")
        assert _error_code(err.value) == 0x24
        x.freeDaq()
        x.allocDaq(1)
        with pytest.raises(XcpResponseError) as err:  # a DAQ list on an event the slave does not have
            x.setDaqListMode(daq_list_number=0, mode=0x10, event_channel_number=3, prescaler=1, priority=0)
        assert _error_code(err.value) == 0x22
        assert x.getId(5).length == len(a2l_epk)  # and the slave keeps serving
        x.disconnect()
    summary = server.summary()
    assert summary["connected"] and summary["activations"] == []


def _cell(side, mass=1800.0, gear=8.658):
    """(i, j) of the grid point nearest the scenario's operating point."""
    return (int(np.argmin(np.abs(np.asarray(side["axes"]["mass"]) - mass))),
            int(np.argmin(np.abs(np.asarray(side["axes"]["gear_ratio"]) - gear))))


def test_a_downloaded_cell_changes_the_response_as_the_spec_predicts(tmp_path):
    """Double build: K0 at the operating point's cell +30 % on the working page before the tip-in, then the
    ECU back on the reference page during the response. The loop's outputs equal the spec loop's with the
    same edit switched in and out at the samples the server applied them, bit for bit; the edit changed
    the response; before it, and with the reference page, the reference map runs."""
    server = Server(tmp_path / "out", "--precision", "double")
    objects = _objects(server.a2l)
    ds = load_sidecar(SIDECAR)
    side = json.loads(SIDECAR.read_text())
    n_gear = len(side["axes"]["gear_ratio"])
    i, j = _cell(side)
    K = np.array(ds.K, dtype=float)
    K[i, j, 0] *= 1.3
    with _master(server.port) as x:
        x.connect()
        x.shortDownload(objects[f"{NAME}_K0"][0] + 8 * (i * n_gear + j), 0, np.float64(K[i, j, 0]).tobytes())
        # Wait for the tip-in (the rate-limited request leaves its 10 N m, read over XCP), then put the
        # ECU on the reference page during the response.
        d_ff = objects["aj_example_out.d_ff"][0]
        deadline = time.monotonic() + 20.0
        while np.frombuffer(x.shortUpload(8, d_ff), "<f8")[0] < 20.0 and time.monotonic() < deadline:
            time.sleep(0.005)
        x.setCalPage(0x01, 0, 1)
        x.disconnect()
    summary = server.summary()
    acts = [(a["sample"], a["page"], a["accepted"]) for a in summary["activations"]]
    assert [(p, ok) for _, p, ok in acts] == [("working", True), ("reference", True)], acts
    edited = dataclasses.replace(ds, K=K)
    spec = _spec_run(ds, [(acts[0][0], edited.tables("empc")), (acts[1][0], ds.tables("empc"))])
    for key in ("torque", "d_ff", "u"):
        assert summary["trace"][key] == spec[key], key  # bit for bit: the double build is the spec
    reference = _spec_run(ds, [])
    tip, on, back = int(round(1.0 / ds.config.controller.ts)), acts[0][0], acts[1][0]
    assert on < tip < back  # the edit was in before the tip-in, the reference page after it
    assert summary["trace"]["torque"][:on] == reference["torque"][:on]
    assert summary["trace"]["torque"][tip:back] != reference["torque"][tip:back]  # the edit changed it


def test_a_page_that_breaks_the_map_rules_is_not_activated(tmp_path):
    """A NaN in K0 is refused (``<name>_sil_cal_status``, read over XCP, says 2); the cell written back
    is accepted (0); then a changed sample time (read-only) is refused (2). The loop runs on the last
    good page, its outputs the unedited map's bit for bit (double build)."""
    server = Server(tmp_path / "out", "--precision", "double")
    objects = _objects(server.a2l)
    status_address = objects[f"{NAME}_sil_cal_status"][0]
    with _master(server.port) as x:
        x.connect()
        assert np.frombuffer(x.shortUpload(4, status_address), "<u4")[0] == 0
        def status_becomes(wanted):
            # the server applies a download between two samples: wait until it has (bounded)
            deadline = time.monotonic() + 10.0
            status = None
            while time.monotonic() < deadline:
                status = int(np.frombuffer(x.shortUpload(4, status_address), "<u4")[0])
                if status == wanted:
                    break
                time.sleep(0.005)
            return status

        cell = objects[f"{NAME}_K0"][0] + 8 * 13
        original = bytes(x.shortUpload(8, cell))
        x.shortDownload(cell, 0, np.float64(np.nan).tobytes())
        assert status_becomes(2) == 2
        x.shortDownload(cell, 0, original)
        assert status_becomes(0) == 0  # the page is good again: accepted
        x.shortDownload(objects[f"{NAME}_ts"][0], 0, np.float64(0.02).tobytes())
        assert status_becomes(2) == 2
        x.disconnect()
    summary = server.summary()
    acts = summary["activations"]
    assert [a["accepted"] for a in acts] == [False, True, False], acts
    assert "map rules" in acts[0]["reason"] and "read-only" in acts[2]["reason"]
    assert summary["trace"]["torque"] == _spec_run(load_sidecar(SIDECAR), [])["torque"]


def test_bad_endpoints_are_refused(tmp_path, capsys):
    from calib_cli.main import main

    for endpoint, text in (("10.0.0.1:5555", "loopback"), ("127.0.0.1:70000", "HOST:PORT"), ("localhost", "HOST:PORT")):
        assert main(["sil", str(SIDECAR), "--xcp", endpoint, "-o", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1 and "Traceback" not in err, err
        assert not (tmp_path / "x").exists()


def test_a_daq_list_records_the_whole_run_as_the_loop_ran_it(tmp_path):
    """pyxcp's dynamic DAQ (its own allocation, ODT packing and DTO decoding) of torque, flags and the
    observer states at the loop's event, started before the first sample (--start daq): one record per
    sample, equal to the loop's own outputs of that sample, timestamps k ts."""
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    server = Server(tmp_path / "out", "--start", "daq")
    objects = _objects(server.a2l)
    names = ["aj_example_out.torque", "aj_example_out.d_ff", "aj_example_out.u", "aj_example_out.xh[0]",
             "aj_example_out.xh[1]", "aj_example_out.flags", "aj_example_ctx.xh[0]", "aj_example_ctx.xh[1]"]
    kinds = {n: ("U32" if n.endswith("flags") else "F32") for n in names}
    rows = []

    class Collect(DaqOnlinePolicy):
        def initialize(self):
            pass

        def finalize(self):
            pass

        def on_daq_list(self, daq_list, timestamp0, timestamp1, payload):
            rows.append((timestamp1, list(payload)))

    from pyxcp import Master
    from pyxcp.config import create_application_from_config, set_application

    app = create_application_from_config({"Transport": {"Eth": {"host": "127.0.0.1", "port": server.port,
                                                                "protocol": "UDP"}}}, log_level=logging.WARNING)
    set_application(app)  # the policy asks for the application (else it parses this process' argv)
    daq = Collect([DaqList(name="loop", event_num=0, stim=False, enable_timestamps=True,
                           measurements=[(n, objects[n][0], 0, kinds[n]) for n in names], priority=0, prescaler=1)])
    with Master("eth", config=app, policy=daq) as x:
        x.connect()
        daq.setup()
        daq.start()
        deadline = time.monotonic() + 30.0
        n_samples = int(round(DURATION / 0.01))
        while len(rows) < n_samples and time.monotonic() < deadline:
            time.sleep(0.05)
        daq.stop()
        x.disconnect()
    summary = server.summary()
    assert summary["samples"] == n_samples and len(rows) == n_samples, (summary["samples"], len(rows))
    trace = summary["trace"]
    got = {n: np.array([r[1][k] for r in rows]) for k, n in enumerate(names)}
    for key in ("torque", "d_ff", "u"):
        np.testing.assert_array_equal(got[f"aj_example_out.{key}"].astype(np.float32),
                                      np.asarray(trace[key], dtype=np.float32), err_msg=key)
    np.testing.assert_array_equal(got["aj_example_out.flags"], trace["flags"])
    assert np.ptp(got["aj_example_out.torque"]) > 50.0  # the tip-in is in it
    # the slave's timestamps (1 us ticks, as ns): sample k at k ts
    assert [r[0] for r in rows] == [k * 10_000_000 for k in range(n_samples)]


def test_an_edit_made_before_the_run_runs_from_its_first_sample(tmp_path):
    """With --start daq the run waits for the master; a K0 cell downloaded then, before any sample, is
    applied before the first one (activation at sample 0) and the loop's outputs are the spec's with the
    edit from the start, bit for bit (double build); the status reads 0 (the working page runs)."""
    server = Server(tmp_path / "out", "--precision", "double", "--start", "daq", "--wait", "30")
    objects = _objects(server.a2l)
    ds = load_sidecar(SIDECAR)
    side = json.loads(SIDECAR.read_text())
    i, j = _cell(side)
    K = np.array(ds.K, dtype=float)
    K[i, j, 0] *= 1.3
    with _master(server.port) as x:
        x.connect()
        x.shortDownload(objects[f"{NAME}_K0"][0] + 8 * (i * len(side["axes"]["gear_ratio"]) + j), 0,
                        np.float64(K[i, j, 0]).tobytes())
        x.disconnect()  # the master leaves without starting DAQ: the run starts now
    summary = server.summary()
    assert [(a["sample"], a["page"], a["accepted"]) for a in summary["activations"]] == [(0, "working", True)]
    spec = _spec_run(ds, [(0, dataclasses.replace(ds, K=K).tables("empc"))])
    assert summary["trace"]["torque"] == spec["torque"]
    assert summary["trace"]["torque"] != _spec_run(ds, [])["torque"]


def _law_sidecar(folder: Path) -> Path:
    """The built-in map with a synthetic optimal feedforward law (tests/law_maps.py) and
    ``feedforward.kind: optimal``, its files written to ``folder``: the sidecar's path."""
    from codegen.render import render_map
    from law_maps import with_synthetic_law

    ds = with_synthetic_law(load_sidecar(SIDECAR))
    cfg = ds.config.model_copy(update={"feedforward": ds.config.feedforward.model_copy(update={"kind": "optimal"})})
    folder.mkdir()
    for name, data in render_map(dataclasses.replace(ds, config=cfg, hash=None)).items():
        (folder / name).write_bytes(data)
    return folder / f"{NAME}.json"


def _law_spec_torque(ds, law_map) -> list:
    """The spec's LawLoop (empc) with the law ``law_map`` run on the scenario: the torque of every sample."""
    from firmware_sim.ecu.law_loop import LawLoop

    class Law:
        controller = "empc"

        def __init__(self):
            self.loop, self.torque = LawLoop(ds.tables("empc"), "empc", law_map=law_map), []

        def init(self, n, request, mass, gear):
            return self.loop.init(n, request, mass, gear)

        def step(self, state, *inputs):
            out, state = self.loop.step(state, *inputs)
            self.torque.append(float(out.torque[0]))
            return out, state

    spec = Law()
    scenario = _scenario()
    simulate(scenario, spec, scenario_plant(ds.config, scenario))
    return spec.torque


def _download(x, address: int, data: bytes) -> None:
    for at in range(0, len(data), 240):
        x.shortDownload(address + at, 0, data[at:at + 240])


def test_the_optimal_feedforwards_law_is_served_and_runs(tmp_path):
    """A map with the optimal feedforward's law (AJ_FF_LAW), double build: the A2L passes a2ltool --check
    --strict and describes the law's region as a memory segment of its size; every law table uploaded from
    its A2L address is the sidecar's, bit for bit; a download of the law as it is is accepted, then one
    of taps that no longer sum to 1 is refused (status 2, the loop keeps the last good page, whose law
    is a copy the master's bytes do not reach); the law's state is measurable; the run's outputs are the
    spec's LawLoop, bit for bit."""
    path = _law_sidecar(tmp_path / "law_map")
    server = Server(tmp_path / "out", "--precision", "double", sidecar=path)
    a2ltool = Path(sys.executable).with_name("a2ltool")
    check = subprocess.run([str(a2ltool), str(server.a2l), "--check", "--strict"], capture_output=True, text=True)
    assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout + check.stderr
    objects = _objects(server.a2l)
    law = json.loads(path.read_text())["feedforward_law"]
    tables = {f"{NAME}_ff_law_period": law["shuffle_period"]}
    for fb in ("ff", "lqr", "empc"):
        tables[f"{NAME}_ff_law_{fb}_slope"] = law[fb]["slope_factor"]
        tables[f"{NAME}_ff_law_{fb}_taps"] = law[fb]["taps"]
    # the law's memory segment: at 0x400000, its size the bytes of every law table (asserted below)
    segment = re.search(rf"MEMORY_SEGMENT {NAME}_law \"[^\"]*\" DATA RAM INTERN 0x400000 (0x[0-9A-F]+) ",
                        server.a2l.read_text())
    assert segment, "no law memory segment in the SIL A2L"
    size = int(segment.group(1), 16)
    with _master(server.port) as x:
        x.connect()
        # First (the run is 2 s from the CONNECT, one command answered per sample): the eMPC set's slopes
        # downloaded as they are, a new page with the same law, accepted (the loop then runs on a copy of
        # the working law region) ...
        slopes = np.asarray(tables[f"{NAME}_ff_law_empc_slope"], dtype="<f8").tobytes()
        _download(x, objects[f"{NAME}_ff_law_empc_slope"][0], slopes)
        time.sleep(0.1)  # applied at a sample of its own
        # ... then a period of 20 s at the first point (outside AJ_B_FF_PERIOD: aj_set_map refuses it) ...
        _download(x, objects[f"{NAME}_ff_law_period"][0], np.float64(20.0).tobytes())
        time.sleep(0.1)
        # ... then tap 3 of every class and point 0.5 up (in AJ_B_FF_TAP, so aj_set_map would take it, but
        # the taps no longer sum to 1): refused, and never read by a sample (the loop reads its copy, not
        # the bytes the master writes).
        taps = np.array(tables[f"{NAME}_ff_law_empc_taps"], dtype="<f8")
        taps[..., 3] += 0.5
        _download(x, objects[f"{NAME}_ff_law_empc_taps"][0], taps.tobytes())
        tables[f"{NAME}_ff_law_empc_taps"] = taps  # what the working page now holds
        period = np.array(tables[f"{NAME}_ff_law_period"], dtype="<f8")
        period.flat[0] = 20.0
        tables[f"{NAME}_ff_law_period"] = period
        total = 0
        for obj, values in tables.items():
            values = np.asarray(values, dtype="<f8")
            total += values.nbytes
            assert _upload(x, objects[obj][0], values.nbytes) == values.tobytes(), obj
        assert total == size
        # After the run (2 s from the CONNECT, paced in real time; the server lingers while connected):
        # the law's state of the last sample, read at its A2L addresses.
        time.sleep(DURATION + 1.0)
        state = {m: _upload(x, objects[f"aj_example_ctx.{m}"][0], 8 if m == "law_out" else 4)
                 for m in ("law_out", "law_class", "law_still")}
        status = _upload(x, objects[f"{NAME}_sil_cal_status"][0], 4)
        x.disconnect()
    summary = server.summary()
    assert int.from_bytes(status, "little") == 2, summary["activations"]
    # one activation per download command answered (a sample each): the slopes' accepted, then the taps' refused
    accepted = [a["accepted"] for a in summary["activations"]]
    n = accepted.index(False)
    assert {a["page"] for a in summary["activations"]} == {"working"} and n > 0
    assert accepted == [True] * n + [False] * (len(accepted) - n)
    assert summary["activations"][n]["reason"].startswith("the page fails the loop's map rules")  # the period
    assert any("the law's empc taps of class 0 at mass 1650 kg, gear 6.5 sum to 1.5 (they must sum to 1)" ==
               a["reason"] for a in summary["activations"][n:]), summary["activations"][n:]
    assert summary["samples"] == round(DURATION / load_sidecar(path).config.controller.ts)
    # Settled on the tip-in's request: the law's last output is the run's last d_ff, its class one of the
    # three (not a reversal's), its rate limiter still for at least a window.
    assert np.frombuffer(state["law_out"], "<f8")[0] == summary["trace"]["d_ff"][-1]
    assert int.from_bytes(state["law_class"], "little") < 3
    assert int.from_bytes(state["law_still"], "little") >= 12
    assert summary["feedforward"] == "optimal" and summary["precision"] == "double"
    assert (tmp_path / "out" / "empc_optimal.csv").is_file() and not (tmp_path / "out" / "empc.csv").exists()
    ds = load_sidecar(path)
    assert summary["trace"]["torque"] == _law_spec_torque(ds, ds.feedforward_law)


def test_an_edited_law_downloaded_before_the_run_runs_from_its_first_sample(tmp_path):
    """The law is calibratable as the tables: the eMPC set's slope factors scaled by 0.8 and two taps of
    every class moved by 0.01 (their sum kept), downloaded before the run (--start daq), are activated at
    sample 0; the run's torque is the spec LawLoop's with the edited law, bit for bit, and not the
    unedited law's."""
    import copy

    path = _law_sidecar(tmp_path / "law_map")
    ds = load_sidecar(path)
    law = copy.deepcopy(ds.feedforward_law)
    law["empc"]["slope_factor"] = np.asarray(law["empc"]["slope_factor"]) * 0.8
    taps = np.array(law["empc"]["taps"], dtype=float)
    taps[..., 0] -= 0.01
    taps[..., 1] += 0.01
    law["empc"]["taps"] = taps
    server = Server(tmp_path / "out", "--precision", "double", "--start", "daq", "--wait", "30", sidecar=path)
    objects = _objects(server.a2l)
    with _master(server.port) as x:
        x.connect()
        for key, obj in (("slope_factor", "slope"), ("taps", "taps")):
            _download(x, objects[f"{NAME}_ff_law_empc_{obj}"][0], np.asarray(law["empc"][key], "<f8").tobytes())
        x.disconnect()  # the master leaves without starting DAQ: the run starts now
    summary = server.summary()
    assert [(a["sample"], a["page"], a["accepted"]) for a in summary["activations"]] == [(0, "working", True)]
    assert summary["trace"]["torque"] == _law_spec_torque(ds, law)
    assert summary["trace"]["torque"] != _law_spec_torque(ds, ds.feedforward_law)



@pytest.mark.parametrize("name", [f"{NAME}_sil.a2l", "sil.json", "empc.csv"])
def test_a_foreign_file_of_an_output_name_stops_the_run_before_anything_is_written(tmp_path, name):
    """Found by a user check: a file of the user's named like one the run writes stopped the run only
    after the A2L was written and the scenario had run. Now it is refused first: exit 2, one line, the
    folder as it was (no A2L, no manifest)."""
    out = tmp_path / "out"
    out.mkdir()
    (out / name).write_text("mine")
    proc = subprocess.run([sys.executable, "-m", "calib_cli.main", "sil", str(SIDECAR), "--xcp", "127.0.0.1:0",
                           "--scenario", "tip_in_80", "--duration", str(DURATION), "--wait", "0", "--linger", "0",
                           "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "exists and calib did not write it" in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stdout == ""
    assert sorted(p.name for p in out.iterdir()) == [name] and (out / name).read_text() == "mine"


@pytest.mark.parametrize("real", ["c_float", "c_double"])
def test_the_servers_law_rule_in_both_precisions(real):
    """``law_problem`` (what calib sil adds to aj_set_map's bands) on the law region of either build: the
    synthetic law as the build holds it (float32 or float64) passes; a tap moved by 1e-4 (the sum off by
    more than the float32 tool's 1e-6 plus the build's rounding) is named by its mass and gear; a pair of
    taps moved so the sum stays but a partial sum leaves the step-response band is named as that."""
    import ctypes

    from calib.feedforward_law import CLASS_BOUNDS, TAPS
    from firmware_sim.sil.xcp_memory import law_problem
    from law_maps import with_synthetic_law

    ds = with_synthetic_law(load_sidecar(SIDECAR))
    law, c_real = ds.feedforward_law, getattr(ctypes, real)
    dtype = np.float32 if real == "c_float" else np.float64
    parts = [("period", law["shuffle_period"])]
    for fb in ("ff", "lqr", "empc"):
        parts += [(f"{fb}_slope", law[fb]["slope_factor"]), (f"{fb}_taps", law[fb]["taps"])]

    def region(taps_empc):
        data, offsets, pos = [], {}, 0
        for name, values in parts:
            values = taps_empc if name == "empc_taps" else values
            arr = np.asarray(values, dtype=dtype).ravel()
            offsets[f"{NAME}_ff_law_{name}"] = pos
            pos += arr.nbytes
            data.append(arr.tobytes())
        return b"".join(data), offsets

    args = (c_real, ds.mass_axis, ds.gear_axis, len(CLASS_BOUNDS) + 1, TAPS)
    assert law_problem(*region(law["empc"]["taps"]), *args) == ""
    taps = np.array(law["empc"]["taps"], dtype=float)
    taps[2, 3, 1, 0] += 1e-4
    where = f"the law's empc taps of class 1 at mass {ds.mass_axis[2]:g} kg, gear {ds.gear_axis[3]:g}"
    assert law_problem(*region(taps), *args).startswith(f"{where} sum to 1.0001")
    taps = np.array(law["empc"]["taps"], dtype=float)
    taps[2, 3, 1, 0] += 2.0
    taps[2, 3, 1, 1] -= 2.0
    assert law_problem(*region(taps), *args) == (
        f"{where}: the filter's step response leaves [-0.25, 1.5] (the sum of taps 00 .. 00 is "
        f"{float(np.float32(taps[2, 3, 1, 0]) if real == 'c_float' else taps[2, 3, 1, 0]):.9g})")
