"""The XCP slave's protocol layer (``aj_xcp.c``) over ctypes, no socket: every packet is answered within
the standard's bounds and never touches memory outside its regions (hypothesis over the whole packet
space: every command code, every length up to past MAX_CTO, addresses at and across every region
boundary)."""

from __future__ import annotations

import ctypes
import shutil
import struct
from functools import partial
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from codegen.render import render_map
from codegen.sidecar import load_sidecar
from firmware_sim.ecu.c_binding import CLibrary
from firmware_sim.sil.server import Region, Slave


REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")

MAX_CTO = 248
MAX_DTO = 248
GUARD = 16
ERRORS = {0x00, 0x11, 0x20, 0x21, 0x22, 0x23, 0x24, 0x26, 0x27, 0x28, 0x29, 0x2A, 0x30}
#: Regions: (address, size, writable, two pages).
REGIONS = ((0x1000, 40, False, False), (0x2000, 300, True, True), (0x3000, 64, False, True),
           (0x4000, 32, True, False))
DOWNLOADS = (0xF0, 0xED)


@pytest.fixture(scope="module")
def lib():
    library = CLibrary(render_map(load_sidecar(REPO / "maps" / "thesis_van.json")), "thesis_van", "float", xcp=True)
    lib = library.lib  # the aj_xcp_* prototypes: CLibrary(xcp=True)
    assert lib.aj_xcp_sizeof() >= ctypes.sizeof(Slave)
    return lib


def _slave(lib):
    """A zeroed aj_xcp_t (its whole size) and the view of its first members."""
    buf = ctypes.create_string_buffer(lib.aj_xcp_sizeof())
    slave = Slave.from_buffer(buf)
    slave._buf = buf
    return slave


class Memory:
    """Guarded buffers for REGIONS: working and reference pages, each with GUARD bytes either side."""

    def __init__(self):
        self.pages = []
        for k, (address, size, writable, two) in enumerate(REGIONS):
            work = (ctypes.c_uint8 * (size + 2 * GUARD))(*[(k * 37 + i) & 0xFF for i in range(size + 2 * GUARD)])
            ref = (ctypes.c_uint8 * (size + 2 * GUARD))(*[(k * 91 + 3 * i) & 0xFF for i in range(size + 2 * GUARD)])
            self.pages.append((work, ref if two else None))
        self.regions = (Region * len(REGIONS))(*[
            Region(address, size, ctypes.addressof(work) + GUARD,
                   ctypes.addressof(ref) + GUARD if ref is not None else None, 1 if writable else 0)
            for (address, size, writable, _), (work, ref) in zip(REGIONS, self.pages)])

    def snapshot(self):
        return [(bytes(w), bytes(r) if r is not None else None) for w, r in self.pages]


def _cmd(lib, slave, *b) -> bytes:
    """The response to the packet of bytes ``b``."""
    return _command(lib, slave, bytes(b))[1]


def _command(lib, slave, packet: bytes):
    res = (ctypes.c_uint8 * MAX_CTO)()
    n = lib.aj_xcp_command(ctypes.byref(slave), packet, len(packet), res)
    return n, bytes(res[:n])


_ADDRESSES = st.sampled_from(sorted({v & 0xFFFFFFFF for a, s, *_ in REGIONS
                                     for v in (a - 1, a, a + 1, a + s - 4, a + s - 1, a + s, a + s + 1)}
                                    | {0, 0xFFFFFFFF, 0xFFFFFFFC}))
_CODES = st.sampled_from([0xFF, 0xFE, 0xFD, 0xFC, 0xFB, 0xFA, 0xF6, 0xF5, 0xF4, 0xF0, 0xED, 0xEB, 0xEA,
                          0xD6, 0xD5, 0xD4, 0xD3, 0xE2, 0xE1, 0xE0, 0xDE, 0xDD, 0xDA, 0xD9, 0xE3, 0xDF, 0xD2, 0x00,
                          0x7F])


@st.composite
def packets(draw):
    code = draw(_CODES)
    n = draw(st.sampled_from([0, 1, 4, 8, 100, 239, 240, 241, 246, 247, 248, 255]))
    address = draw(_ADDRESSES)
    ext = draw(st.sampled_from([0, 0, 0, 1]))
    head = bytes([code, n & 0xFF, draw(st.integers(0, 3)), ext]) + struct.pack("<I", address)
    tail = draw(st.binary(min_size=0, max_size=260))
    packet = (head + tail)[:draw(st.integers(0, 265))]
    return packet if packet else bytes([code])


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(program=st.lists(packets(), min_size=1, max_size=12), connect_first=st.booleans())
@example(program=[bytes([0xF0, 4, 1, 2, 3, 4])], connect_first=True)  # DOWNLOAD at MTA 0: outside
@example(program=[bytes([0xED, 4, 0, 0]) + struct.pack("<I", 0x2000 + 300 - 2) + b"abcd"], connect_first=True)
def test_every_packet_is_answered_within_bounds_and_regions(lib, program, connect_first):
    """Invariants: a response is at most MAX_CTO bytes and starts with 0xFF or 0xFE plus a defined error
    code; not connected, only CONNECT is answered; no guard byte, no reference page and no read-only
    region ever changes; the working page of a writable region changes only on a positive response to
    a download, and only there."""
    mem = Memory()
    slave = _slave(lib)
    lib.aj_xcp_init(ctypes.byref(slave), mem.regions, len(REGIONS), 0x1000, 39)
    if connect_first:
        assert _command(lib, slave, b"\xff\x00")[0] == 8
    for packet in program:
        before = mem.snapshot()
        connected = slave.connected
        n, res = _command(lib, slave, packet)
        assert n <= MAX_CTO
        if packet[0] != 0xFF and not connected:
            assert n == 0  # silent until CONNECT
        if n:
            assert res[0] in (0xFF, 0xFE)
            if res[0] == 0xFE:
                assert n == 2 and res[1] in ERRORS, res.hex()
        after = mem.snapshot()
        positive_download = n > 0 and res[0] == 0xFF and packet[0] in DOWNLOADS
        for k, ((w0, r0), (w1, r1), (_, size, writable, _)) in enumerate(zip(before, after, REGIONS)):
            assert r0 == r1, f"reference page of region {k} changed"
            assert w0[:GUARD] == w1[:GUARD] and w0[GUARD + size:] == w1[GUARD + size:], f"guard of region {k}"
            if w0 != w1:
                assert writable and positive_download, (k, packet.hex(), res.hex())
        # An event after every packet: DTOs within MAX_DTO each and within the buffer, nothing past it.
        packets, lengths = _event(lib, slave, cap=300)
        assert all(0 < n <= MAX_DTO for n in lengths) and sum(lengths) <= 300


def _event(lib, slave, cap=4096, timestamp=0x01020304):
    buf = (ctypes.c_uint8 * (cap + GUARD))(*([0xA5] * (cap + GUARD)))
    lengths = (ctypes.c_uint16 * 32)()
    n = lib.aj_xcp_event(ctypes.byref(slave), 0, timestamp, buf, cap, lengths, 32)
    assert bytes(buf[cap:]) == b"\xa5" * GUARD
    out, pos = [], 0
    for k in range(n):
        out.append(bytes(buf[pos:pos + lengths[k]]))
        pos += lengths[k]
    return out, [lengths[k] for k in range(n)]


def test_upload_reads_the_selected_page_and_download_writes_the_working_page(lib):
    mem = Memory()
    slave = _slave(lib)
    lib.aj_xcp_init(ctypes.byref(slave), mem.regions, len(REGIONS), 0x1000, 39)
    _command(lib, slave, b"\xff\x00")
    work, ref = mem.pages[1]
    short_upload = bytes([0xF4, 8, 0, 0]) + struct.pack("<I", 0x2000 + 10)
    assert _command(lib, slave, short_upload)[1] == b"\xff" + bytes(work[GUARD + 10:GUARD + 18])
    assert _command(lib, slave, b"\xeb\x02\x00\x01")[1] == b"\xff"  # XCP access: reference page
    assert _command(lib, slave, short_upload)[1] == b"\xff" + bytes(ref[GUARD + 10:GUARD + 18])
    assert _command(lib, slave, bytes([0xED, 2, 0, 0]) + struct.pack("<I", 0x2000) + b"zz")[1] == b"\xfe\x23"
    assert _command(lib, slave, b"\xeb\x02\x00\x00")[1] == b"\xff"
    assert _command(lib, slave, bytes([0xF6, 0, 0, 0]) + struct.pack("<I", 0x2000 + 5))[1] == b"\xff"
    assert _command(lib, slave, b"\xf0\x03xyz")[1] == b"\xff"
    assert bytes(work[GUARD + 5:GUARD + 8]) == b"xyz"
    assert _command(lib, slave, b"\xf0\x01!")[1] == b"\xff"  # the MTA moved on
    assert bytes(work[GUARD + 8:GUARD + 9]) == b"!"
    # A transfer that would cross the end of a region is refused, nothing written.
    snap = mem.snapshot()
    assert _command(lib, slave, bytes([0xED, 4, 0, 0]) + struct.pack("<I", 0x2000 + 298) + b"abcd")[1] == b"\xfe\x24"
    assert mem.snapshot() == snap
    # GET_ID(EPK) points the MTA at the EPK: an UPLOAD of its length reads it.
    res = _command(lib, slave, b"\xfa\x05")[1]
    assert res[0] == 0xFF and struct.unpack("<I", res[4:8])[0] == 39
    assert _command(lib, slave, b"\xf5\x27")[1] == b"\xff" + bytes(mem.pages[0][0][GUARD:GUARD + 39])
    assert _command(lib, slave, b"\xfc")[1] == b"\xfe\x00"  # SYNCH
    assert _command(lib, slave, b"\xfe")[1] == b"\xff"  # DISCONNECT: silent from now on
    assert _command(lib, slave, short_upload) == (0, b"")


def test_dynamic_daq_samples_the_entries_at_the_event(lib):
    """FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE (timestamps),
    START_STOP_DAQ_LIST (select), START_STOP_SYNCH (start): each event gives one DTO per ODT, the PID its
    absolute ODT number, the first with the timestamp, the entries' bytes as memory holds them now; the
    sequence and pool rules give their errors; STOP and DISCONNECT end it."""
    mem = Memory()
    slave = _slave(lib)
    lib.aj_xcp_init(ctypes.byref(slave), mem.regions, len(REGIONS), 0x1000, 39)
    cmd = partial(_cmd, lib, slave)
    cmd(0xFF, 0)
    assert cmd(0xD4, 0, 0, 0, 2) == b"\xfe\x29"  # ALLOC_ODT before ALLOC_DAQ
    assert cmd(0xD6) == b"\xff"
    assert cmd(0xD5, 0, 5, 0) == b"\xfe\x30"  # more lists than the pool
    assert cmd(0xD5, 0, 1, 0) == b"\xff"
    assert cmd(0xD4, 0, 0, 0, 2) == b"\xff"
    assert cmd(0xD3, 0, 0, 0, 0, 2) == b"\xff" and cmd(0xD3, 0, 0, 0, 1, 1) == b"\xff"
    assert cmd(0xD5, 0, 1, 0) == b"\xfe\x29"  # ALLOC_DAQ after ALLOC_ODT_ENTRY
    assert cmd(0xE2, 0, 0, 0, 0, 0) == b"\xff"
    assert cmd(0xE1, 0xFF, 4, 0, *struct.pack("<I", 0x2000 + 8)) == b"\xff"
    assert cmd(0xE1, 0xFF, 2, 0, *struct.pack("<I", 0x9000)) == b"\xfe\x24"  # unmapped
    assert cmd(0xE1, 0xFF, 2, 0, *struct.pack("<I", 0x3000 + 2)) == b"\xff"
    assert cmd(0xE1, 0xFF, 2, 0, *struct.pack("<I", 0x3000 + 2)) == b"\xfe\x29"  # past the ODT's entries
    assert cmd(0xE2, 0, 0, 0, 1, 0) == b"\xff" and cmd(0xE1, 0xFF, 3, 0, *struct.pack("<I", 0x4000)) == b"\xff"
    assert cmd(0xE0, 0x12, 0, 0, 0, 0, 1, 0) == b"\xfe\x27"  # STIM: not supported
    assert cmd(0xE0, 0x10, 0, 0, 1, 0, 1, 0) == b"\xfe\x22"  # event 1: there is only event 0
    assert cmd(0xE0, 0x10, 0, 0, 0, 0, 1, 0) == b"\xff"
    assert _event(lib, slave)[0] == []  # not started
    assert cmd(0xDE, 2, 0, 0) == b"\xff\x00" and cmd(0xDD, 1) == b"\xff"
    assert cmd(0xFD)[1] & 0x40  # GET_STATUS: DAQ running
    work = mem.pages[1][0]
    work[GUARD + 8] = 0x5A  # memory changed before the event: the DTO has the new byte
    dtos, _ = _event(lib, slave, timestamp=0x0A0B0C0D)
    assert dtos == [b"\x00" + struct.pack("<I", 0x0A0B0C0D) + bytes(work[GUARD + 8:GUARD + 12])
                    + bytes(mem.pages[2][0][GUARD + 2:GUARD + 4]),
                    b"\x01" + bytes(mem.pages[3][0][GUARD:GUARD + 3])]
    assert cmd(0xEB, 0x01, 0, 1) == b"\xff"  # the ECU on the reference page: the DTO reads it
    assert _event(lib, slave)[0][0][5:9] == bytes(mem.pages[1][1][GUARD + 8:GUARD + 12])
    assert cmd(0xE1, 0xFF, 1, 0, *struct.pack("<I", 0x2000)) == b"\xfe\x29"  # pointer at the end
    assert cmd(0xDD, 0) == b"\xff" and _event(lib, slave)[0] == []  # stop all
    assert cmd(0xDE, 1, 0, 0) == b"\xff\x00" and len(_event(lib, slave)[0]) == 2  # start one list
    assert cmd(0xFE) == b"\xff" and _event(lib, slave)[0] == []  # DISCONNECT clears DAQ


def test_an_odt_that_would_not_fit_one_dto_is_refused(lib):
    """WRITE_DAQ past MAX_DTO for its ODT (the PID, room for a timestamp on a list's first ODT, the entries):
    ERR_DAQ_CONFIG; 32 ODTs at their largest all arrive in one event."""
    mem = Memory()
    slave = _slave(lib)
    lib.aj_xcp_init(ctypes.byref(slave), mem.regions, len(REGIONS), 0x1000, 39)
    cmd = partial(_cmd, lib, slave)
    cmd(0xFF, 0)
    assert cmd(0xD6) == b"\xff" and cmd(0xD5, 0, 1, 0) == b"\xff" and cmd(0xD4, 0, 0, 0, 32) == b"\xff"
    for j in range(32):
        assert cmd(0xD3, 0, 0, 0, j, 2) == b"\xff"
    assert cmd(0xE2, 0, 0, 0, 0, 0) == b"\xff"
    assert cmd(0xE1, 0xFF, 243, 0, *struct.pack("<I", 0x2000)) == b"\xff"  # 1 + 4 + 243 = 248
    assert cmd(0xE1, 0xFF, 1, 0, *struct.pack("<I", 0x2000)) == b"\xfe\x2a"  # one byte more: ERR_DAQ_CONFIG
    for j in range(1, 32):
        assert cmd(0xE2, 0, 0, 0, j, 0) == b"\xff"
        assert cmd(0xE1, 0xFF, 243, 0, *struct.pack("<I", 0x2000)) == b"\xff"
        assert cmd(0xE1, 0xFF, 4, 0, *struct.pack("<I", 0x2000)) == b"\xff"  # 1 + 243 + 4 = 248
    assert cmd(0xE0, 0x10, 0, 0, 0, 0, 1, 0) == b"\xff" and cmd(0xDE, 1, 0, 0) == b"\xff\x00"
    assert cmd(0xDF, 0, 0, 0)[:2] == b"\xff\x90"  # GET_DAQ_LIST_MODE: timestamp, running
    dtos, lengths = _event(lib, slave, cap=32 * 248)
    assert len(dtos) == 32 and lengths == [248] * 32 and [d[0] for d in dtos] == list(range(32))
    assert cmd(0xE3, 0, 0, 0) == b"\xff" and _event(lib, slave, cap=32 * 248)[0] == []  # CLEAR_DAQ_LIST
