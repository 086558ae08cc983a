"""ctypes binding of the C ECU loop, with the ECU-loop interface of :mod:`firmware_sim.ecu.ecu_loop`.

Every function gets ``argtypes`` and ``restype``; the struct layouts are
checked against the sizes and offsets the C code exports (``aj_abi_info``)
when a library is loaded, so a mismatched build fails loudly, not silently.
"""

from __future__ import annotations

import atexit
import ctypes
import shutil

import numpy as np

from calib.controllers import MAP_KINDS, map_kind
from calib.map_dataset import SCALAR_KEYS
from calib.errors import ToolError
from calib.map_record import POINT_LEN, RECORD_USED
from codegen.epk import loop_abi_version
from firmware_sim.ecu.build import build_shared, coverage_dir, law_taps
from firmware_sim.ecu.ecu_loop import EcuOutput, EcuState
from firmware_sim.ecu.spec_loop import CONTROLLERS

__all__ = ["CLibrary", "CLoop", "CTRL", "FfLaw", "INIT_ALLOW_UNVERIFIED", "INIT_ERRORS"]

CTRL = {"none": 0, "ff": 1, "lqr": 2, "empc": 2, "empc_lash": 3}
#: aj_init option: accept a map that failed verification.
INIT_ALLOW_UNVERIFIED = 0x01
#: aj_init return codes other than 0.
INIT_ERRORS = {-1: "NULL context, unknown controller or option, or an unusable map",
               -2: "the map failed verification (verified != 1); --allow-unstable runs it anyway"}


class FfLaw(ctypes.Structure):
    """``aj_ff_law_t`` (aj_map.h) on the host, what ``aj_map_t.ff_law`` points at in an ``AJ_FF_LAW``
    build: the period table, and set 0 (ff) and set 1 (the map kind's) of the slope factors and taps
    (pointers to the build's reals)."""
    _fields_ = [("period", ctypes.c_void_p), ("slope", ctypes.c_void_p * 2), ("taps", ctypes.c_void_p * 2)]


def _structs(real, law_taps: int = 0):
    """ctypes mirrors of the public structs; ``law_taps`` > 0: a build with ``AJ_FF_LAW`` (that many taps)."""
    class Inputs(ctypes.Structure):
        _fields_ = [("omega_m", real), ("omega_w", real), ("request", real), ("mass", real), ("gear", real)]

    class Outputs(ctypes.Structure):
        _fields_ = [("torque", real), ("d_ff", real), ("u", real), ("xh", real * 2), ("flags", ctypes.c_uint32)]

    class Map(ctypes.Structure):
        _fields_ = [("abi_version", ctypes.c_uint32), ("epk", ctypes.c_char_p),
                    ("name", ctypes.c_char_p), ("hash", ctypes.c_char_p), ("n_mass", ctypes.c_uint32),
                    ("n_gear", ctypes.c_uint32)] + [(f, ctypes.POINTER(real)) for f in (
                        "mass_axis", "gear_axis")] + [("tables", ctypes.POINTER(real) * RECORD_USED),
                                                      ("points", ctypes.POINTER(real))] + [
                    (f, real) for f in SCALAR_KEYS] + [("verified", ctypes.c_uint32)] + (
                    [("ff_law", ctypes.c_void_p)] if law_taps else [])

    class Ctx(ctypes.Structure):
        _fields_ = [("map", ctypes.POINTER(Map)), ("ctrl", ctypes.c_uint32), ("d_ff", real), ("u_prev", real),
                    ("xh", real * 2), ("mass", real), ("gear", real), ("mass_idx", ctypes.c_uint32),
                    ("gear_idx", ctypes.c_uint32), ("lash_mode", ctypes.c_int32), ("lash_from", ctypes.c_int32),
                    ("lash_q", real), ("lash_n", real), ("lash_res", real), ("lash_ahat", real), ("lash_mhat", real),
                    ("y_prev", real), ("torque_prev", real)] + (
                    [("law_r", real), ("law_prev", real), ("law_out", real), ("law_hist", real * (2 * law_taps)),
                     ("law_pos", ctypes.c_uint32), ("law_still", ctypes.c_uint32),
                     ("law_taps", ctypes.c_void_p), ("law_slope", real),
                     ("law_point", ctypes.c_uint32), ("law_class", ctypes.c_uint32),
                     ("law_choose", ctypes.c_uint32)] if law_taps else [])

    return Inputs, Outputs, Map, Ctx


#: The fields of :class:`EcuState` that ``aj_ctx_t`` holds as scalars (``xh`` is the pair).
_STATE_SCALARS = ("d_ff", "u_prev", "mass", "gear", "lash_mode", "lash_from", "lash_q", "lash_n", "lash_res",
                  "lash_ahat", "lash_mhat", "y_prev", "torque_prev")


def context_state(contexts) -> EcuState:
    """A ctypes array of ``aj_ctx_t`` (on the host or read back from the
    target) as an :class:`~firmware_sim.ecu.ecu_loop.EcuState` (float64 copies)."""
    cols = {f: np.array([getattr(x, f) for x in contexts]) for f in _STATE_SCALARS}
    return EcuState(xh=np.array([[x.xh[0], x.xh[1]] for x in contexts]), **cols)


def expected_abi(structs, real) -> list[int]:
    """What ``aj_abi_info(k)`` must return for ctypes ``structs`` (Inputs,
    Outputs, Map, Ctx) of real type ``real``: version, sizes and offsets
    (``AJ_N_TABLES`` and ``sizeof(aj_point_t)`` from the record field table, :mod:`calib.map_record`)."""
    I, O, M, C = structs
    return [loop_abi_version(), ctypes.sizeof(real),
            ctypes.sizeof(I), *(getattr(I, f).offset for f in ("omega_m", "omega_w", "request", "mass", "gear")),
            ctypes.sizeof(O), *(getattr(O, f).offset for f in ("torque", "d_ff", "u", "xh", "flags")),
            ctypes.sizeof(C), *(getattr(C, f).offset for f in ("map", "ctrl", "d_ff", "u_prev", "xh", "mass", "gear",
                                                               "mass_idx", "gear_idx", "lash_mode", "lash_from",
                                                               "lash_q", "lash_n", "lash_res", "lash_ahat",
                                                               "lash_mhat", "y_prev", "torque_prev")),
            *((getattr(C, "law_r").offset, getattr(C, "law_hist").offset, getattr(C, "law_choose").offset,
               getattr(M, "ff_law").offset) if hasattr(C, "law_r") else ()),
            ctypes.sizeof(M), *(getattr(M, f).offset for f in ("n_mass", "mass_axis", "tables", "points")), RECORD_USED,
            POINT_LEN * ctypes.sizeof(real),
            *(getattr(M, f).offset for f in ("ts", "d_min", "mass_min", "gear_max", "lash_detect", "lash_timeout",
                                             "verified"))]


class CLibrary:
    """A loaded build of the loop and one map.

    Parameters
    ----------
    map_files : dict
        From :func:`codegen.render.render_map`.
    map_name : str
    precision : {"float", "double"}
    xcp : bool
        Build the XCP slave in too (``aj_xcp_*``, :mod:`firmware_sim.sil.server`).
    """

    def __init__(self, map_files: dict, map_name: str, precision: str = "float", workdir=None, xcp: bool = False):
        self.precision = precision
        self.path = build_shared(map_files, map_name, precision, workdir, xcp=xcp)
        try:
            self.lib = ctypes.CDLL(str(self.path))
        except OSError as exc:
            raise ToolError(f"{self.path.name}: the built library does not load: {exc}") from None
        # The mapping survives the file; remove the build directory at exit,
        # except in a coverage build, whose counters are written there (.gcda,
        # next to the compiler's .gcno) when the process ends, after atexit.
        if coverage_dir() is None:
            atexit.register(shutil.rmtree, self.path.parent, True)
        self.real = ctypes.c_double if precision == "double" else ctypes.c_float
        #: Taps of the optimal feedforward's law the build runs (0: the rate limiter).
        self.law_taps = law_taps(map_files)
        self.Inputs, self.Outputs, self.Map, self.Ctx = _structs(self.real, self.law_taps)
        lib, real = self.lib, self.real
        lib.aj_abi_count.argtypes, lib.aj_abi_count.restype = [], ctypes.c_uint32
        lib.aj_abi_info.argtypes, lib.aj_abi_info.restype = [ctypes.c_uint32], ctypes.c_uint32
        lib.aj_init.argtypes = [ctypes.POINTER(self.Ctx), ctypes.POINTER(self.Map), ctypes.c_uint32, real, real, real,
                                ctypes.c_uint32]
        lib.aj_init.restype = ctypes.c_int
        lib.aj_reset.argtypes = [ctypes.POINTER(self.Ctx), real, real, real]
        lib.aj_set_map.argtypes = [ctypes.POINTER(self.Ctx), ctypes.POINTER(self.Map), ctypes.c_uint32]
        lib.aj_set_map.restype = ctypes.c_int
        lib.aj_reset.restype = None
        lib.aj_step.argtypes = [ctypes.POINTER(self.Ctx), ctypes.POINTER(self.Inputs), ctypes.POINTER(self.Outputs)]
        lib.aj_step.restype = None
        lib.aj_sim_step_batch.argtypes = [ctypes.POINTER(self.Ctx), ctypes.c_uint32, ctypes.POINTER(ctypes.c_double),
                                          ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_uint32)]
        lib.aj_sim_step_batch.restype = None
        if xcp:
            _declare_xcp(lib)
        self._check_abi()
        self.maps = {kind: self.Map.in_dll(lib, f"{map_name}_{kind}_map") for kind in MAP_KINDS}

    def _check_abi(self, structs=None, real=None):
        """Compare the ctypes layouts (default: this library's) with the C export."""
        expected = expected_abi(structs or (self.Inputs, self.Outputs, self.Map, self.Ctx), real or self.real)
        got = [self.lib.aj_abi_info(k) for k in range(self.lib.aj_abi_count())]
        if got != expected:
            raise ToolError(f"{self.path.name}: struct layout mismatch between C and ctypes: C {got}, Python {expected}")


class CLoop:
    """The C loop for a batch of vehicles (implements :class:`~firmware_sim.ecu.ecu_loop.EcuLoop`).

    The state is the array of the n C contexts (``aj_ctx_t``); ``step``
    copies it and steps the copy, so the argument stays as it was.

    Parameters
    ----------
    library : CLibrary
    controller : {"none", "ff", "lqr", "empc", "empc_lash"}
        ``lqr`` runs the map's LQR records (gamma = -1) through the same code.
    allow_unverified : bool
        Pass ``AJ_INIT_ALLOW_UNVERIFIED``: run a map that failed verification
        (``aj_init`` refuses it otherwise).
    """

    def __init__(self, library: CLibrary, controller: str = "empc", allow_unverified: bool = False):
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {controller!r})")
        self.library = library
        self.options = INIT_ALLOW_UNVERIFIED if allow_unverified else 0
        self.controller = controller
        self.map = library.maps[map_kind(controller)]

    def init(self, n, request, mass, gear):
        """n C contexts initialised by ``aj_init`` (a ctypes array of ``aj_ctx_t``)."""
        contexts = (self.library.Ctx * n)()
        req, m, g = (np.broadcast_to(np.asarray(a, dtype=float), (n,)) for a in (request, mass, gear))
        for v in range(n):
            rc = self.library.lib.aj_init(ctypes.byref(contexts[v]), ctypes.byref(self.map), CTRL[self.controller],
                                          float(req[v]), float(m[v]), float(g[v]), self.options)
            if rc != 0:
                raise ToolError(f"aj_init refused the map (returned {rc}): {INIT_ERRORS.get(rc, 'unknown error')}")
        return contexts

    snapshot = staticmethod(context_state)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        """One sample for every vehicle: ``(EcuOutput, next contexts)``.

        One C call (``aj_sim_step_batch``) steps the n contexts; each input is
        rounded to the build's real type as a single ``aj_step`` call through
        ctypes would round it, so the bits are those of n single steps.
        """
        contexts = type(state).from_buffer_copy(state)
        n = len(contexts)
        inputs = np.empty((n, 5))
        for j, a in enumerate((omega_m, omega_w, request, mass, gear)):
            inputs[:, j] = a
        out = np.empty((n, 5))
        flags32 = np.empty(n, dtype=np.uint32)
        dbl = ctypes.POINTER(ctypes.c_double)
        self.library.lib.aj_sim_step_batch(contexts, n, inputs.ctypes.data_as(dbl), out.ctypes.data_as(dbl),
                                           flags32.ctypes.data_as(ctypes.POINTER(ctypes.c_uint32)))
        flags = flags32.astype(np.int64)
        output = EcuOutput(torque=out[:, 0], d_ff=out[:, 1], u=out[:, 2], xh=out[:, 3:5], flags=flags)
        return output, contexts


def _declare_xcp(lib) -> None:
    """The prototypes of the XCP slave (``aj_xcp.h``) and its UDP layer (``aj_xcp_udp.c``); the
    ``aj_xcp_t`` and ``aj_xcp_udp_t`` pass as ``void *`` (callers size them with the ``*_sizeof``)."""
    vp, u8p, u16, u32 = ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint16, ctypes.c_uint32
    for name, args, res in (
            ("aj_xcp_sizeof", [], u32), ("aj_xcp_udp_sizeof", [], u32),
            ("aj_xcp_init", [vp, vp, u32, u32, u32], None),
            ("aj_xcp_command", [vp, ctypes.c_char_p, u32, u8p], u32),
            ("aj_xcp_take_events", [vp], u32),
            ("aj_xcp_event", [vp, u16, u32, u8p, u32, vp, u32], u32),
            ("aj_xcp_daq_running", [vp], u32),
            ("aj_xcp_udp_open", [vp, ctypes.c_char_p, u16], ctypes.c_int),
            ("aj_xcp_udp_port", [vp], u16),
            ("aj_xcp_udp_poll", [vp, vp, u32], u32),
            ("aj_xcp_udp_event", [vp, vp, u16, u32], u32),
            ("aj_xcp_udp_close", [vp], None)):
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
