"""The cross-built loop on an emulated Cortex-M4F (processor in the loop, no hardware).

The ELF from :func:`firmware_sim.ecu.cross_build.cross_build` is loaded into a
Unicorn CPU emulator (QEMU's ARM core, CPU model Cortex-M4, Thumb-2, M
profile) and its functions are called directly, as the firmware's task would
call them: arguments in r0-r3 and s0-s15 (hard-float AAPCS), a return address
that stops the emulation. :class:`ArmTarget` grants full access to CP10 and
CP11 in CPACR, as a firmware's start-up code must before the first FPU
instruction (Unicorn itself runs FPU instructions without it: it does not
model the NOCP usage fault, so that step is not checked here).

:class:`ArmLoop` has the interface of :class:`firmware_sim.ecu.c_binding.CLoop`,
so the closed loop, the replays and ``calib simulate --engine arm`` run the
target build against the same plant. Counting instructions hooks every
executed instruction (a Python call each): slow, so only when asked.
"""

from __future__ import annotations

import ctypes
from collections import Counter
from dataclasses import dataclass

import numpy as np

from calib.controllers import map_kind
from calib.errors import ToolError
from firmware_sim.ecu.c_binding import CTRL, _structs, context_state, expected_abi
from firmware_sim.ecu.cross_build import TargetBuild
from firmware_sim.ecu.ecu_loop import EcuOutput
from firmware_sim.ecu.spec_loop import CONTROLLERS

__all__ = ["ArmTarget", "ArmLoop", "StepCount", "CYCLE_MODEL"]

_CODE_BASE = 0x00000000  # the ELF's segments (the default arm-none-eabi layout starts at 0x8000)
_CODE_SIZE = 0x00100000
_RAM_BASE = 0x20000000  # Cortex-M SRAM region: contexts, inputs, outputs, stack
_RAM_SIZE = 0x00040000
_RETURN = _CODE_BASE + _CODE_SIZE - 0x10  # mapped, never code: reaching it ends a call
_CPACR_CP10_CP11 = 0xF << 20

#: Cycle estimate per executed instruction on a Cortex-M4 with zero-wait-state
#: memory (Cortex-M4 TRM, instruction timing): 1 cycle each, plus
#: ``divide_sqrt`` for VDIV.F32 / VSQRT.F32 (14 cycles), ``load_store`` for a
#: single load or store (2 cycles; back-to-back pipelining ignored, so an upper
#: bound), ``per_register`` for every register of a multiple load/store, push
#: or pop, and ``taken_branch`` for the pipeline refill after a taken branch.
CYCLE_MODEL = {"divide_sqrt": 13, "load_store": 1, "per_register": 1, "taken_branch": 2}


def _target_structs(real, law_taps: int = 0):
    """The public structs as laid out on the 32-bit target: pointers are 4 bytes (``law_taps`` > 0: a
    build with ``AJ_FF_LAW``, its law state in the context and its tables' pointer in the map)."""
    out = []
    for host in _structs(real, law_taps):
        fields = []
        for name, typ in host._fields_:
            if typ in (ctypes.c_char_p, ctypes.c_void_p) or (isinstance(typ, type) and issubclass(typ, ctypes._Pointer)):
                typ = ctypes.c_uint32
            elif issubclass(typ, ctypes.Array) and issubclass(typ._type_, ctypes._Pointer):
                typ = ctypes.c_uint32 * typ._length_  # an array of pointers (aj_map_t.tables)
            fields.append((name, typ))
        out.append(type(host.__name__ + "Arm", (ctypes.LittleEndianStructure,), {"_fields_": fields}))
    return tuple(out)


def _f32_bits(x) -> int:
    with np.errstate(over="ignore", invalid="ignore"):
        return int(np.asarray(x, dtype=np.float32).view(np.uint32))


@dataclass
class StepCount:
    """What one counted call executed.

    Attributes
    ----------
    instructions : int
        Instructions executed from entry to return, callees included.
    cycles : int
        Estimate by :data:`CYCLE_MODEL`.
    divide_sqrt : int
        VDIV.F32 and VSQRT.F32 executed.
    taken_branches : int
    """

    instructions: int
    cycles: int
    divide_sqrt: int
    taken_branches: int


class ArmTarget:
    """A loaded target build.

    Parameters
    ----------
    build : TargetBuild
    """

    def __init__(self, build: TargetBuild):
        from elftools.elf.elffile import ELFFile
        from unicorn import UC_ARCH_ARM, UC_HOOK_CODE, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn import arm_const as arm

        self.build = build
        self._arm = arm
        self._hook_code = UC_HOOK_CODE
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(arm.UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(_CODE_BASE, _CODE_SIZE)
        uc.mem_map(_RAM_BASE, _RAM_SIZE)
        with open(build.elf, "rb") as fh:
            elf = ELFFile(fh)
            for seg in elf.iter_segments():
                if seg["p_type"] == "PT_LOAD" and seg["p_memsz"]:
                    if not _CODE_BASE <= seg["p_vaddr"] < seg["p_vaddr"] + seg["p_memsz"] <= _RETURN:
                        raise ToolError(f"{build.elf.name}: segment at {seg['p_vaddr']:#x} outside the code region")
                    uc.mem_write(seg["p_vaddr"], seg.data() + bytes(seg["p_memsz"] - seg["p_filesz"]))
            self.symbols = {s.name: s["st_value"] for s in elf.get_section_by_name(".symtab").iter_symbols() if s.name}
        uc.reg_write(arm.UC_ARM_REG_C1_C0_2, uc.reg_read(arm.UC_ARM_REG_C1_C0_2) | _CPACR_CP10_CP11)
        self.uc = uc
        self._heap = _RAM_BASE
        self._stack_top = _RAM_BASE + _RAM_SIZE
        self._decoded = {}

    def alloc(self, size: int) -> int:
        """Address of ``size`` zeroed bytes of target RAM (8-byte aligned, never freed)."""
        addr = self._heap
        self._heap += (size + 7) & ~7
        if self._heap > self._stack_top - 0x4000:
            raise MemoryError("target RAM exhausted (16 KiB are kept for the stack)")
        return addr

    def write(self, addr: int, data: bytes) -> None:
        self.uc.mem_write(addr, bytes(data))

    def read(self, addr: int, size: int) -> bytes:
        return bytes(self.uc.mem_read(addr, size))

    def call(self, function: str, ints=(), floats=(), count: bool = False):
        """Call ``function`` with integer/pointer and float arguments (AAPCS-VFP).

        Returns ``r0`` (unsigned 32-bit), and a :class:`StepCount` when ``count``.
        """
        arm, uc = self._arm, self.uc
        for reg, v in zip((arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3), ints):
            uc.reg_write(reg, int(v) & 0xFFFFFFFF)
        for k, v in enumerate(floats):
            uc.reg_write(getattr(arm, f"UC_ARM_REG_S{k}"), _f32_bits(v))
        uc.reg_write(arm.UC_ARM_REG_SP, self._stack_top)
        uc.reg_write(arm.UC_ARM_REG_LR, _RETURN | 1)
        trace = None
        if count:
            trace = Counter()
            state = {"prev": None, "taken": 0}

            def on_code(_uc, address, size, _data):
                prev = state["prev"]
                if prev is not None and address != prev[0] + prev[1]:
                    state["taken"] += 1
                state["prev"] = (address, size)
                trace[(address, size)] += 1

            hook = uc.hook_add(self._hook_code, on_code)
            uc.ctl_flush_tb()  # code translated before the hook existed would run uncounted
        try:
            uc.emu_start(self.symbols[function] | 1, _RETURN)
        finally:
            if count:
                uc.hook_del(hook)
                uc.ctl_flush_tb()
        r0 = uc.reg_read(arm.UC_ARM_REG_R0)
        if not count:
            return r0
        # The return to _RETURN itself is a taken branch the hook does not see.
        return r0, self._estimate(trace, state["taken"] + 1)

    def _decode(self, address: int, size: int):
        key = (address, size)
        if key not in self._decoded:
            import capstone

            md = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
            md.detail = True
            insn = next(md.disasm(self.read(address, size), address), None)
            self._decoded[key] = (insn.mnemonic, insn.op_str, len(insn.operands)) if insn else ("?", "", 0)
        return self._decoded[key]

    def _estimate(self, trace: Counter, taken: int) -> StepCount:
        m = CYCLE_MODEL
        instructions = cycles = divsqrt = 0
        for (address, size), n in trace.items():
            mnemonic, _ops, n_ops = self._decode(address, size)
            base = mnemonic.split(".")[0]
            extra = 0
            if base in ("vdiv", "vsqrt"):
                extra = m["divide_sqrt"]
                divsqrt += n
            elif base in ("push", "pop", "vpush", "vpop") or base.startswith(("ldm", "stm", "vldm", "vstm")):
                extra = m["per_register"] * max(n_ops - (0 if base in ("push", "pop", "vpush", "vpop") else 1), 1)
            elif base.startswith(("ldr", "str", "vldr", "vstr")):
                extra = m["load_store"]
            instructions += n
            cycles += n * (1 + extra)
        cycles += m["taken_branch"] * taken
        return StepCount(instructions=instructions, cycles=cycles, divide_sqrt=divsqrt, taken_branches=taken)

    def abi(self) -> list[int]:
        """``aj_abi_info(k)`` for every k, from the target build."""
        return [self.call("aj_abi_info", [k]) for k in range(self.call("aj_abi_count"))]


class ArmLoop:
    """The emulated target build for a batch of vehicles (implements
    :class:`~firmware_sim.ecu.ecu_loop.EcuLoop`, like :class:`~firmware_sim.ecu.c_binding.CLoop`).

    The state is an array of n target contexts (``aj_ctx_t`` as laid out on
    the target); ``step`` copies each into target RAM, runs ``aj_step`` there
    and reads it back into a new array, so the argument stays as it was.

    Parameters
    ----------
    target : ArmTarget
        A float build (the FPU is single precision); a map built with
        ``AJ_FF_LAW`` runs the optimal feedforward's law (its context holds
        the law's state).
    controller : {"none", "ff", "lqr", "empc", "empc_lash"}
    count : bool
        Count instructions and cycles of every ``aj_step`` (slow);
        :attr:`counts` collects them.
    init_options : int
        Passed to ``aj_init`` after its float arguments (in r3; ignored by an
        ``aj_init`` without that parameter).
    """

    def __init__(self, target: ArmTarget, controller: str = "empc", count: bool = False, init_options: int = 0):
        if controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)} (got {controller!r})")
        self.target = target
        self.controller = controller
        self.law_taps = target.build.law_taps
        self.Inputs, self.Outputs, self.Map, self.Ctx = _target_structs(ctypes.c_float, self.law_taps)
        got = target.abi()
        want = expected_abi((self.Inputs, self.Outputs, self.Map, self.Ctx), ctypes.c_float)
        if got != want:
            raise ToolError(f"{target.build.elf.name}: struct layout mismatch between the target and Python: "
                               f"target {got}, Python {want}")
        self.map_addr = target.symbols[f"{target.build.map_name}_{map_kind(controller)}_map"]
        self.count = count
        self.init_options = int(init_options)
        self.counts: list[StepCount] = []
        self._ctx = target.alloc(ctypes.sizeof(self.Ctx))
        self._in = target.alloc(ctypes.sizeof(self.Inputs))
        self._out = target.alloc(ctypes.sizeof(self.Outputs))

    def init(self, n, request, mass, gear):
        """n contexts initialised by ``aj_init`` on the target."""
        req, m, g = (np.broadcast_to(np.asarray(a, dtype=float), (n,)) for a in (request, mass, gear))
        contexts = (self.Ctx * n)()
        size = ctypes.sizeof(self.Ctx)
        for v in range(n):
            self.target.write(self._ctx, bytes(size))
            rc = self.target.call("aj_init", [self._ctx, self.map_addr, CTRL[self.controller], self.init_options],
                                  [req[v], m[v], g[v]])
            if rc != 0:
                raise ToolError("aj_init on the target rejected the map or controller")
            contexts[v] = self.Ctx.from_buffer_copy(self.target.read(self._ctx, size))
        return contexts

    snapshot = staticmethod(context_state)

    def step(self, state, omega_m, omega_w, request, mass, gear):
        """One sample for every vehicle on the target: ``(EcuOutput, next contexts)``."""
        contexts = type(state).from_buffer_copy(state)
        n = len(contexts)
        cols = [np.broadcast_to(np.asarray(a, dtype=float), (n,)) for a in (omega_m, omega_w, request, mass, gear)]
        with np.errstate(over="ignore", invalid="ignore"):
            rows = np.column_stack(cols).astype(np.float32)  # what ctypes' c_float does on the host
        out = np.empty((n, 5))
        flags = np.empty(n, dtype=np.int64)
        inp = self.Inputs()
        T, size_c, size_o = self.target, ctypes.sizeof(self.Ctx), ctypes.sizeof(self.Outputs)
        for v in range(n):
            inp.omega_m, inp.omega_w, inp.request, inp.mass, inp.gear = (float(x) for x in rows[v])
            T.write(self._in, bytes(inp))
            T.write(self._ctx, bytes(contexts[v]))
            if self.count:
                _, c = T.call("aj_step", [self._ctx, self._in, self._out], count=True)
                self.counts.append(c)
            else:
                T.call("aj_step", [self._ctx, self._in, self._out])
            contexts[v] = self.Ctx.from_buffer_copy(T.read(self._ctx, size_c))
            o = self.Outputs.from_buffer_copy(T.read(self._out, size_o))
            out[v] = (o.torque, o.d_ff, o.u, o.xh[0], o.xh[1])
            flags[v] = o.flags
        output = EcuOutput(torque=out[:, 0], d_ff=out[:, 1], u=out[:, 2], xh=out[:, 3:5], flags=flags)
        return output, contexts
