"""The SIL run of ``calib sil``: the C loop and the plant, the loop served as an XCP slave on UDP.

Every sample, between two ``aj_step`` calls, the server answers every
pending XCP command (``aj_xcp_udp_poll``: bounded, non-blocking), then
applies what the commands asked of the loop:

* a download to the working page (the calibration segment, or the optimal
  feedforward's law region of a law build), or ``SET_CAL_PAGE`` (ECU) to the
  working page: the working page becomes a candidate map, activated by
  ``aj_set_map`` only if it passes the loop's map rules and keeps the
  read-only objects (``ts``, the derived backlash scalars, the LQR gamma)
  of the reference; otherwise the loop keeps the last good page and the
  measurement ``<name>_sil_cal_status`` says ``2`` (rejected);
* ``SET_CAL_PAGE`` (ECU) to the reference page: the generated map.

No torn reads: ``aj_step`` reads only a map's RAM records and scalars, and
a candidate is built and packed between samples into one of two map structs
the loop is not running on (double buffering); the master writes only the
working page bytes, which no sample reads.
"""

from __future__ import annotations

import ctypes
import time
from dataclasses import asdict, dataclass

import numpy as np

from calib.controllers import map_kind
from calib.map_record import POINT_LEN
from calib.errors import ConfigError, ToolError
from firmware_sim.ecu.c_binding import CLoop, FfLaw, INIT_ALLOW_UNVERIFIED
from firmware_sim.sil.xcp_memory import (AXES_ADDRESS, CAL_ADDRESS, CAL_STATUS, EPK_ADDRESS, LAW_ADDRESS, MEAS_ADDRESS,
                                         XCP, CalLayout, law_problem, law_region, status_address)

__all__ = ["XcpServer", "XcpLoop", "Activation"]

#: aj_xcp.h constants (read from the header).
WRITABLE, EVENT_WRITTEN, EVENT_ECU_PAGE, PAGE_REFERENCE = (XCP[k] for k in ("WRITABLE", "EVENT_WRITTEN", "EVENT_ECU_PAGE",
                                                                            "PAGE_REFERENCE"))
#: Datagrams answered per poll at most: every loop in the server is bounded.
MAX_DATAGRAMS = 64
#: Poll period while the server waits for a master, for the DAQ start or lingers, s.
POLL_S = 0.0002


class Region(ctypes.Structure):
    _fields_ = [("address", ctypes.c_uint32), ("size", ctypes.c_uint32), ("working", ctypes.c_void_p),
                ("ref", ctypes.c_void_p), ("flags", ctypes.c_uint32)]


class Slave(ctypes.Structure):
    """The first members of ``aj_xcp_t`` (the DAQ pools follow; the whole size is ``aj_xcp_sizeof``)."""
    _fields_ = [("regions", ctypes.c_void_p), ("n_regions", ctypes.c_uint32), ("epk_address", ctypes.c_uint32),
                ("epk_length", ctypes.c_uint32), ("mta", ctypes.c_uint32), ("events", ctypes.c_uint32),
                ("connected", ctypes.c_uint8), ("ecu_page", ctypes.c_uint8), ("xcp_page", ctypes.c_uint8)]


@dataclass
class Activation:
    """One request of the master to change what the loop runs on, at sample ``sample``."""

    sample: int
    page: str
    accepted: bool
    reason: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


class XcpServer:
    """The slave's memory and its UDP socket.

    Parameters
    ----------
    library : CLibrary
        Built with ``xcp=True``.
    epk : str
    host : str
        A loopback address (127.0.0.0/8).
    port : int
        0 picks a free port (:attr:`port` says which).
    """

    def __init__(self, library, epk: str, host: str, port: int):
        lib = self.lib = library.lib  # its aj_xcp_* prototypes are declared by CLibrary(xcp=True)
        if lib.aj_xcp_sizeof() < ctypes.sizeof(Slave):
            raise ToolError(f"aj_xcp_t is {lib.aj_xcp_sizeof()} B in C, less than its first "
                            f"{ctypes.sizeof(Slave)} B in Python")
        real = library.real
        maps = library.maps
        n_cells = maps["empc"].n_mass * maps["empc"].n_gear
        self.layout = CalLayout.of(maps["empc"].name.decode(), n_cells, ctypes.sizeof(real))
        reference = self.layout.page(maps)
        self.reference = (ctypes.c_uint8 * len(reference)).from_buffer_copy(reference)
        self.working = (ctypes.c_uint8 * len(reference)).from_buffer_copy(reference)
        text = epk.encode("ascii")
        self.epk = (ctypes.c_uint8 * (len(text) + 1)).from_buffer_copy(text + b"\0")
        m = maps["empc"]
        axes = np.concatenate([np.ctypeslib.as_array(m.mass_axis, shape=(m.n_mass,)),
                               np.ctypeslib.as_array(m.gear_axis, shape=(m.n_gear,))]).tobytes()
        self.axes = (ctypes.c_uint8 * len(axes)).from_buffer_copy(axes)
        self.structs = (library.Inputs, library.Outputs, library.Ctx)
        self.meas = (ctypes.c_uint8 * (status_address(self.structs) - MEAS_ADDRESS + 4))()
        regions = [Region(EPK_ADDRESS, len(self.epk), None, ctypes.addressof(self.epk), 0),
                   Region(CAL_ADDRESS, len(self.working), ctypes.addressof(self.working),
                          ctypes.addressof(self.reference), WRITABLE),
                   Region(AXES_ADDRESS, len(self.axes), None, ctypes.addressof(self.axes), 0),
                   Region(MEAS_ADDRESS, len(self.meas), ctypes.addressof(self.meas), None, 0)]
        #: A2L name -> offset in the law region (a build with the optimal feedforward's law), else None;
        #: the region's bytes (0 without).
        self.law_offsets, self.law_size = None, 0
        if library.law_taps:
            from calib.feedforward_law import CLASS_BOUNDS

            data, self.law_offsets = law_region(maps["empc"].name.decode(), maps, real, n_cells,
                                                len(CLASS_BOUNDS) + 1, library.law_taps)
            # Calibratable as the tables: a working copy the master writes, the generated law as reference.
            self.law_reference = (ctypes.c_uint8 * len(data)).from_buffer_copy(data)
            self.law = (ctypes.c_uint8 * len(data)).from_buffer_copy(data)
            self.law_size = len(data)
            regions.append(Region(LAW_ADDRESS, len(self.law), ctypes.addressof(self.law),
                                  ctypes.addressof(self.law_reference), WRITABLE))
        self.regions = (Region * len(regions))(*regions)
        self._slave_buf = ctypes.create_string_buffer(lib.aj_xcp_sizeof())
        self.slave = Slave.from_buffer(self._slave_buf)  # the fields Python reads, at the start of aj_xcp_t
        lib.aj_xcp_init(ctypes.byref(self.slave), self.regions, len(self.regions), EPK_ADDRESS, len(text))
        self.udp = ctypes.create_string_buffer(lib.aj_xcp_udp_sizeof())
        rc = lib.aj_xcp_udp_open(self.udp, host.encode("ascii", "replace"), int(port))
        if rc == -1:
            raise ConfigError(f"--xcp {host}:{port}: the host must be a loopback address (127.x.y.z); calib sil "
                              "serves on the loopback interface only")
        if rc != 0:
            raise ToolError(f"--xcp {host}:{port}: cannot bind the UDP port (in use, or not permitted)")
        self.port = int(lib.aj_xcp_udp_port(self.udp))

    @property
    def connected(self) -> bool:
        """A master is connected (the slave's own state)."""
        return bool(self.slave.connected)

    def poll(self) -> None:
        """Answer every pending command (bounded)."""
        self.lib.aj_xcp_udp_poll(self.udp, ctypes.byref(self.slave), MAX_DATAGRAMS)

    def take_events(self) -> int:
        """The AJ_XCP_EVENT_* bits since they were last taken, cleared. The slave keeps them, so
        downloads and page switches made while the server waited before the run count at its first
        sample."""
        return int(self.lib.aj_xcp_take_events(ctypes.byref(self.slave)))

    def wait_for_master(self, timeout: float) -> bool:
        """Serve until a master connects or ``timeout`` s passed (polls every :data:`POLL_S`)."""
        end = time.monotonic() + timeout
        while not self.connected and time.monotonic() < end:
            self.poll()
            time.sleep(POLL_S)
        return self.connected

    def wait_for_daq(self, timeout: float) -> bool:
        """Serve until the master starts a DAQ list or ``timeout`` s passed."""
        end = time.monotonic() + timeout
        while self.connected and not self.lib.aj_xcp_daq_running(ctypes.byref(self.slave)) and time.monotonic() < end:
            self.poll()
            time.sleep(POLL_S)
        return bool(self.lib.aj_xcp_daq_running(ctypes.byref(self.slave)))

    def linger(self, timeout: float) -> None:
        """Keep answering until the master disconnects or ``timeout`` s passed."""
        end = time.monotonic() + timeout
        while self.connected and time.monotonic() < end:
            self.poll()
            time.sleep(POLL_S)

    def daq_event(self, timestamp_us: int) -> int:
        """The loop's sample happened (event channel 0): the running DAQ lists' DTOs to the master."""
        return int(self.lib.aj_xcp_udp_event(self.udp, ctypes.byref(self.slave), 0, int(timestamp_us) & 0xFFFFFFFF))

    def close(self) -> None:
        self.lib.aj_xcp_udp_close(self.udp)

    @property
    def ecu_page(self) -> int:
        return int(self.slave.ecu_page)

    def set_status(self, status: str) -> None:
        off = len(self.meas) - 4
        self.meas[off:off + 4] = list(np.uint32(CAL_STATUS[status]).tobytes())

    def publish(self, inputs, outputs, ctx) -> None:
        """The loop's structs of this sample into the measurement region."""
        pos = 0
        for s in (inputs, outputs, ctx):
            b = bytes(s)
            self.meas[pos:pos + len(b)] = list(b)
            pos += len(b)


class XcpLoop:
    """The C loop (an EcuLoop for :func:`firmware_sim.closed_loop.simulate.simulate`) calibrated over XCP.

    Parameters
    ----------
    loop : CLoop
        One vehicle.
    server : XcpServer
    realtime : bool
        Pace the samples at the map's sample time (wall clock).
    """

    def __init__(self, loop: CLoop, server: XcpServer, realtime: bool = False):
        self.inner, self.server, self.realtime = loop, server, realtime
        self.kind = map_kind(loop.controller)
        lib = loop.library
        self.reference = lib.maps[self.kind]
        n = self.reference.n_mass * self.reference.n_gear
        # Two map structs for the working page, each with its RAM records: the loop runs on one, a new
        # page is built in the other (double buffering).
        self.maps = [lib.Map() for _ in range(2)]  # filled from the reference by _candidate
        self.records = [(lib.real * (n * POINT_LEN))() for _ in range(2)]
        # A law build: each map's law, and the copy of the working law region it points at (the master
        # writes the region itself, which no sample reads).
        self.laws = [FfLaw() for _ in range(2)]
        self.law_copies = [(ctypes.c_uint8 * server.law_size)() for _ in range(2)] if server.law_size else None
        self.next = 0
        self.status = "working"  # the working page starts as a copy of the reference
        self.activations: list[Activation] = []
        self.k = 0
        self.t0 = None

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def init(self, n, request, mass, gear):
        if n != 1:
            raise ValueError("calib sil runs one vehicle")
        return self.inner.init(n, request, mass, gear)

    def _candidate(self):
        """The working page as a map struct, or (None, reason)."""
        layout, page, ref = self.server.layout, self.server.working, self.server.reference
        for off, size in layout.read_only():
            if bytes(page[off:off + size]) != bytes(ref[off:off + size]):
                return None, "a read-only object (ts, a derived backlash scalar or the LQR gamma) was changed"
        m = self.maps[self.next]
        ctypes.memmove(ctypes.byref(m), ctypes.byref(self.reference), ctypes.sizeof(m))
        for member, value in layout.scalars(page, self.kind).items():
            setattr(m, member, value)
        real_p = ctypes.POINTER(self.inner.library.real)
        for e in range(len(m.tables)):
            m.tables[e] = ctypes.cast(ctypes.addressof(page) + layout.table_offset(self.kind, e), real_p)
        m.points = ctypes.cast(self.records[self.next], real_p)
        if self.law_copies is not None:
            # The map kind's law (set 0 the feedforward alone's, set 1 the kind's feedback's), from a copy
            # of the working law region; aj_set_map checks its bands as aj_init does.
            copy = self.law_copies[self.next]
            ctypes.memmove(copy, self.server.law, len(copy))
            at = {obj.rsplit("_ff_law_", 1)[1]: ctypes.addressof(copy) + off
                  for obj, off in self.server.law_offsets.items()}
            law = self.laws[self.next]
            law.period = at["period"]
            for k, fb in enumerate(("ff", self.kind)):
                law.slope[k], law.taps[k] = at[f"{fb}_slope"], at[f"{fb}_taps"]
            m.ff_law = ctypes.addressof(law)
            from calib.feedforward_law import CLASS_BOUNDS

            ref, lib = self.reference, self.inner.library
            reason = law_problem(copy, self.server.law_offsets, lib.real,
                                 np.ctypeslib.as_array(ref.mass_axis, shape=(ref.n_mass,)),
                                 np.ctypeslib.as_array(ref.gear_axis, shape=(ref.n_gear,)), len(CLASS_BOUNDS) + 1,
                                 lib.law_taps)
            if reason:
                return None, reason
        return m, ""

    def _apply(self, contexts) -> None:
        self.server.poll()
        events = self.server.take_events()
        if not events & (EVENT_WRITTEN | EVENT_ECU_PAGE):
            return
        lib = self.inner.library.lib
        ctx = ctypes.byref(contexts[0])
        if self.server.ecu_page == PAGE_REFERENCE:
            if self.status != "reference" or events & EVENT_ECU_PAGE:
                rc = lib.aj_set_map(ctx, ctypes.byref(self.reference), self.options)
                self.activations.append(Activation(self.k, "reference", rc == 0, "" if rc == 0 else f"aj_set_map {rc}"))
                if rc == 0:
                    self.status = "reference"
                    self.server.set_status("reference")
            return
        m, reason = self._candidate()
        rc = -1
        if m is not None:
            # An edited page is not re-verified here (calib verify does that on an exported DCM or CDFX):
            # it runs when it passes the loop's map rules, as the reference did.
            rc = lib.aj_set_map(ctx, ctypes.byref(m), self.options | INIT_ALLOW_UNVERIFIED)
            if rc != 0:
                reason = "the page fails the loop's map rules (aj_init: finite, within the bands, the relations)"
        self.activations.append(Activation(self.k, "working", rc == 0, reason))
        if rc == 0:
            self.next = 1 - self.next
            self.status = "working"
            self.server.set_status("working")
        else:
            self.server.set_status("rejected")

    def step(self, state, omega_m, omega_w, request, mass, gear):
        if self.realtime:
            if self.t0 is None:
                self.t0 = time.monotonic()
            delay = self.t0 + self.k * float(self.reference.ts) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self._apply(state)
        out, new = self.inner.step(state, omega_m, omega_w, request, mass, gear)
        lib = self.inner.library
        inputs = lib.Inputs(*(float(np.asarray(v).ravel()[0]) for v in (omega_m, omega_w, request, mass, gear)))
        outputs = lib.Outputs(float(out.torque[0]), float(out.d_ff[0]), float(out.u[0]),
                              (lib.real * 2)(float(out.xh[0, 0]), float(out.xh[0, 1])), int(out.flags[0]))
        self.server.publish(inputs, outputs, new[0])
        self.server.daq_event(round(self.k * float(self.reference.ts) * 1e6))
        self.k += 1
        return out, new
