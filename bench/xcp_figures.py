"""XCP figures of ``calib sil``: SHORT_UPLOAD round trip on loopback, DAQ throughput, the slave's size on the Cortex-M4F.

* Round trip: 2000 ``SHORT_UPLOAD`` of 4 bytes each, once through pyxcp
  (the master a user runs) and once as a bare XCP-on-UDP packet from a
  Python socket (the same slave without the master's own overhead), while
  the server waits for the DAQ start (it polls every 0.2 ms then); median,
  minimum and 99th percentile.
* DAQ: pyxcp's DAQ processor records one list with every loop output and
  context measurement of the A2L at the loop's event while the thesis
  scenario runs as fast as it can (not paced); samples per second and DTO
  payload bytes per second the master received, and the samples lost.
* Size: ``aj_xcp.c`` built for the Cortex-M4F with the bundle's flags
  (``arm-none-eabi-gcc -Os``), its sections, and ``sizeof(aj_xcp_t)`` on
  the target (the caller's RAM, all DAQ pools included).

Usage::

    python bench/xcp_figures.py [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SIDECAR = REPO / "maps" / "thesis_van.json"
XCP = REPO / "firmware_sim" / "ecu" / "c" / "xcp"
N_RTT = 2000


def _server(outdir):
    proc = subprocess.Popen([sys.executable, "-m", "calib_cli.main", "sil", str(SIDECAR), "--xcp", "127.0.0.1:0",
                             "--scenario", "thesis", "--start", "daq", "--wait", "120", "--linger", "5", "-o",
                             str(outdir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    line = proc.stdout.readline()
    m = re.search(r"UDP 127\.0\.0\.1:(\d+); A2L (\S+)", line)
    if not m:
        raise SystemExit(f"calib sil did not start: {line}{proc.stderr.read()}")
    return proc, int(m.group(1)), Path(m.group(2))


def _stats(ns):
    a = np.asarray(ns, dtype=float) / 1e3
    return {"median_us": float(np.median(a)), "min_us": float(a.min()), "p99_us": float(np.percentile(a, 99)),
            "n": int(a.size)}


def _bare_rtt(port, address):
    """SHORT_UPLOAD(4) as raw XCP-on-UDP datagrams (LEN, CTR, packet)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(2.0)
    out = []
    for k in range(N_RTT):
        pkt = bytes([0xF4, 4, 0, 0]) + struct.pack("<I", address)
        msg = struct.pack("<HH", len(pkt), k & 0xFFFF) + pkt
        t0 = time.perf_counter_ns()
        s.sendto(msg, ("127.0.0.1", port))
        data, _ = s.recvfrom(2048)
        out.append(time.perf_counter_ns() - t0)
        assert data[4] == 0xFF, data.hex()
    s.close()
    return out


def measure() -> dict:
    import pya2l
    import pya2l.model as model
    from pyxcp import Master
    from pyxcp.config import create_application_from_config, set_application
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
    from firmware_sim.sil.server import POLL_S

    with tempfile.TemporaryDirectory() as tmp:
        proc, port, a2l = _server(Path(tmp) / "out")
        db = pya2l.import_a2l(str(a2l), in_memory=True)
        meas = {m.name: (m.ecu_address.address, m.datatype) for m in db.query(model.Measurement).all()
                if "flags." not in m.name and not m.name.endswith("_sil_cal_status")}
        k0 = next(c.address for c in db.query(model.Characteristic).all() if c.name == "thesis_van_K0")
        types = {"FLOAT32_IEEE": "F32", "ULONG": "U32", "SLONG": "I32"}
        rows = []

        class Count(DaqOnlinePolicy):
            def initialize(self):
                pass

            def finalize(self):
                pass

            def on_daq_list(self, daq_list, timestamp0, timestamp1, payload):
                rows.append(timestamp0)

        app = create_application_from_config({"Transport": {"Eth": {"host": "127.0.0.1", "port": port,
                                                                    "protocol": "UDP"}}}, log_level=logging.WARNING)
        set_application(app)
        daq = Count([DaqList(name="all", event_num=0, stim=False, enable_timestamps=True,
                             measurements=[(n, a, 0, types[t]) for n, (a, t) in meas.items()], priority=0,
                             prescaler=1)])
        payload = sum(4 for _ in meas)
        with Master("eth", config=app, policy=daq) as x:
            x.connect()
            pyxcp_ns = []
            for _ in range(N_RTT):
                t0 = time.perf_counter_ns()
                x.shortUpload(4, k0)
                pyxcp_ns.append(time.perf_counter_ns() - t0)
            bare_ns = _bare_rtt(port, k0)
            daq.setup()
            daq.start()
            # The run ends when the DTOs stop coming (the server then lingers for the DISCONNECT).
            deadline, seen, quiet_since = time.monotonic() + 120, -1, time.monotonic()
            while time.monotonic() < deadline:
                time.sleep(0.05)
                if len(rows) != seen:
                    seen, quiet_since = len(rows), time.monotonic()
                elif rows and time.monotonic() - quiet_since > 1.0:
                    break
            daq.stop()
            x.disconnect()
        _, err = proc.communicate(timeout=120)
        summary = json.loads((Path(tmp) / "out" / "sil.json").read_text())
    span_s = (rows[-1] - rows[0]) / 1e9 if len(rows) > 1 else float("nan")
    size = _target_size()
    return {"rtt_pyxcp": _stats(pyxcp_ns), "rtt_bare": _stats(bare_ns),
            "daq": {"samples_run": summary["samples"], "samples_received": len(rows),
                    "lost": summary["samples"] - len(rows), "entries": len(meas), "payload_bytes": payload,
                    "samples_per_s": (len(rows) - 1) / span_s, "bytes_per_s": (len(rows) - 1) * payload / span_s},
            "target": size, "server_poll_while_waiting_s": POLL_S}


def _target_size() -> dict:
    """The slave's Cortex-M4F object with the loop's target flags (``cross_build.TARGET_CFLAGS``) and
    the RAM of one ``aj_xcp_t`` (its ``sizeof``, read from a probe object)."""
    from firmware_sim.ecu.cross_build import TARGET_CFLAGS, arm_gcc, section_sizes

    cc = arm_gcc()
    with tempfile.TemporaryDirectory() as tmp:
        obj = Path(tmp) / "aj_xcp.o"
        subprocess.run([cc, *TARGET_CFLAGS, f"-I{XCP}", "-c", str(XCP / "aj_xcp.c"), "-o", str(obj)],
                       check=True, capture_output=True)
        sections = section_sizes(obj)
        probe = Path(tmp) / "size.c"
        probe.write_text('#include "aj_xcp.h"\nconst unsigned aj_xcp_t_size = sizeof(aj_xcp_t);\n')
        pobj = Path(tmp) / "size.o"
        subprocess.run([cc, *TARGET_CFLAGS, "-fdata-sections", f"-I{XCP}", "-c", str(probe), "-o", str(pobj)],
                       check=True, capture_output=True)
        dump = subprocess.run(["arm-none-eabi-objdump", "-s", "-j", ".rodata.aj_xcp_t_size", str(pobj)],
                              check=True, capture_output=True, text=True).stdout
        word = re.search(r"^\s*0000\s+([0-9a-f]{8})", dump, re.M).group(1)
        ram = int.from_bytes(bytes.fromhex(word), "little")
    return {"text_b": sections[".text"], "rodata_b": sections[".rodata"],
            "data_b": sections[".data"] + sections[".bss"], "ctx_b": ram, "flags": " ".join(TARGET_CFLAGS)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    r = measure()
    for key in ("rtt_pyxcp", "rtt_bare"):
        s = r[key]
        print(f"{key}: median {s['median_us']:.1f} us, min {s['min_us']:.1f} us, p99 {s['p99_us']:.1f} us ({s['n']})")
    d = r["daq"]
    print(f"DAQ: {d['samples_received']} of {d['samples_run']} samples, {d['entries']} entries ({d['payload_bytes']} B), "
          f"{d['samples_per_s']:.0f} samples/s, {d['bytes_per_s'] / 1e3:.0f} kB/s")
    t = r["target"]
    print(f"Cortex-M4F: aj_xcp.o .text {t['text_b']} B, .rodata {t['rodata_b']} B, .data/.bss {t['data_b']} B; "
          f"aj_xcp_t {t['ctx_b']} B")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
