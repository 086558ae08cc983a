"""The eMPC's QP as data for the C peers of ``aj_step`` (bench only).

The implicit MPC of :mod:`firmware_sim.peers.impc` (thesis Eqs. 35-39, Np and Nc of
the config) condensed to a QP in the control moves ``dU`` (Nc)::

    min 0.5 dU' H dU + dU' (Fx x + Fd d + Fu u_prev)
    s.t. T_min <= d + u_prev + cumsum(dU) <= T_max     (motor limits, optional)

with ``x(j+1) = A x(j) + B (u(j) + d)``, ``u(j) = u_prev + sum_{i <= min(j, Nc-1)} dU_i``
and tracking error ``F0 d - x(j+1)`` weighted by Q over Np steps, R on dU.
Its unconstrained first move is the explicit law's: ``du0 = -k . [x, d, u_prev]``.

:func:`write_peer_sources` writes this data as a C header for ``c_step.c``
and, when the ``osqp`` package is installed, OSQP's generated embedded C
(osqp 1.x ``codegen``) for the same QP without and with the motor limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The closed-loop run the peers are fed, sample after sample: the thesis
#: manoeuvre (tip-in to 80 N m, tip-out to -20 N m with a gap traversal,
#: tip-in to 200 N m), then a tip-out and a tip-in to the motor's peak torque
#: (250 N m in the default config) so the motor limits bind in part of the
#: constrained solves; one vehicle at the nominal mass and ratio, FF + eMPC.
#: Consecutive states are close, as on an ECU, so OSQP's warm start is the
#: one it would have there.
SEQUENCE_EVENTS = (
    {"name": "tip_in_80", "time": 10.0, "request": 80.0},
    {"name": "tip_out", "time": 15.0, "request": -20.0},
    {"name": "tip_in_200", "time": 25.0, "request": 200.0},
    {"name": "tip_out_2", "time": 30.0, "request": -20.0},
    {"name": "tip_in_limit", "time": 33.0, "request": 250.0},
)
SEQUENCE_DURATION = 37.0  # s


@dataclass(frozen=True)
class ClosedLoopSequence:
    """Consecutive controller samples of :data:`SEQUENCE_EVENTS` in closed loop.

    Attributes
    ----------
    states : ndarray, (n, 4)
        What the eMPC's QP sees at each sample: ``[xh_theta_d (rad),
        xh_dtheta_d (rad/s), d_ff (N m), u_prev (N m)]``.
    inputs : ndarray, (n, 5)
        What ``aj_step`` reads at each sample: ``[omega_m (rad/s), omega_w
        (rad/s), request (N m), mass (kg), gear (-)]``.
    initial_request, mass, gear : float
        ``aj_init``'s arguments (N m, kg, -).
    """

    states: np.ndarray
    inputs: np.ndarray
    initial_request: float
    mass: float
    gear: float


def closed_loop_sequence(config) -> ClosedLoopSequence:
    """Simulate :data:`SEQUENCE_EVENTS` (the Python spec loop, eMPC, exact-step
    plant) and log every sample's QP state and loop inputs."""
    from calib.sweep import map_dataset, sweep
    from firmware_sim.vehicle.scenario import Scenario
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate
    from firmware_sim.ecu.spec_loop import SpecLoop

    sc = Scenario(name="closed_loop_bench", duration=SEQUENCE_DURATION, initial_speed=5.0,
                  initial_request=10.0, events=list(SEQUENCE_EVENTS))
    plant = scenario_plant(config, sc)
    res = simulate(sc, SpecLoop(map_dataset(sweep(config)).tables("empc"), "empc"), plant)
    n = int(round(sc.duration / plant.ts))
    at = slice(0, n * plant.substeps, plant.substeps)  # the rows at the sample instants t_k
    sig = {k: v[at, 0] for k, v in res.signals.items()}
    u_prev = np.concatenate([[0.0], sig["u"][:-1]])  # the loop starts settled with u(-1) = 0
    states = np.column_stack([sig["xh_theta_d"], sig["xh_dtheta_d"], sig["d_ff"], u_prev])
    inputs = np.column_stack([sig["omega_m"], sig["omega_w"], sig["request"], sig["ecu_mass"], sig["ecu_gear"]])
    p = plant.params
    return ClosedLoopSequence(states, inputs, sc.initial_request, float(p.mass[0]), float(p.i[0]))


@dataclass(frozen=True)
class CondensedQp:
    """Condensed QP at one operating point (see the module docstring).

    Attributes
    ----------
    H : ndarray, (Nc, Nc)
        Hessian, (N m)^-2 scaled cost.
    F : ndarray, (Nc, 4)
        Linear term per ``[x0, x1, d, u_prev]``.
    k : ndarray, (4,)
        Explicit first-move gain, ``du0 = -k . [x, d, u_prev]``.
    T : ndarray, (Nc, Nc)
        Lower-triangular ones: ``u(j) - u_prev = (T dU)_j``.
    torque_min, torque_max : float
        Motor limits, N m.
    """

    H: np.ndarray
    F: np.ndarray
    k: np.ndarray
    T: np.ndarray
    torque_min: float
    torque_max: float

    def first_move(self, x, d, u_prev):
        """Unconstrained optimal ``du(0)``, N m, in float64 (closed form)."""
        return -(self.k @ np.array([x[0], x[1], d, u_prev], dtype=float))


def condensed_qp(config, A, B, F0) -> CondensedQp:
    """The QP of :class:`~firmware_sim.peers.impc.ImplicitMpc` for model ``(A, B, F0)``."""
    c, m = config.controller, config.motor
    Np, Nc = c.Np, c.Nc
    Q = np.asarray(c.Q, dtype=float)
    # Stacked prediction X = Sx x0 + Sv v with v(j) = u(j) + d per step.
    Sx = np.zeros((2 * Np, 2))
    Sv = np.zeros((2 * Np, Np))
    P = np.eye(2)
    for j in range(Np):
        P = A @ P
        Sx[2 * j:2 * j + 2] = P
        for i in range(j + 1):
            Sv[2 * j:2 * j + 2, i] = np.linalg.matrix_power(A, j - i) @ B
    # v = (u_prev + d) 1 + Tp dU, with moves held after Nc.
    Tp = np.tril(np.ones((Np, Nc)))
    G = Sv @ Tp
    Qb = np.kron(np.eye(Np), Q)
    H = G.T @ Qb @ G + float(c.R) * np.eye(Nc)
    ones = Sv @ np.ones(Np)
    ref = np.tile(F0, Np)
    # e = ref d - Sx x0 - ones (u_prev + d) - G dU; gradient -G' Qb e at dU = 0.
    F = np.column_stack([G.T @ Qb @ Sx, -(G.T @ Qb @ (ref - ones)), G.T @ Qb @ ones])
    k = np.linalg.solve(H, F)[0]
    return CondensedQp(H, F, k, np.tril(np.ones((Nc, Nc))), float(m.torque_min), float(m.torque_max))


def _c_array(ctype, name, values, fmt="{:.17g}"):
    flat = np.ravel(values)
    body = ", ".join(fmt.format(float(v)) + ("f" if ctype == "float" else "") for v in flat)
    return f"static const {ctype} {name}[{flat.size}] = {{{body}}};\n"


def write_header(qp: CondensedQp, seq: ClosedLoopSequence, path: Path) -> None:
    """``qp_data.h``: the QP, its Cholesky factor and the closed-loop sequence for ``c_step.c``."""
    cases = seq.states
    nc = qp.H.shape[0]
    L = np.linalg.cholesky(qp.H)
    upper = np.triu(qp.H)
    cols = [(i, j) for j in range(nc) for i in range(j + 1)]  # CSC order of triu(H)
    a_cols = [(i, j) for j in range(nc) for i in range(j, nc)]  # CSC order of T
    text = ["/* Generated by bench/qp_peers.py: the eMPC's condensed QP (bench only). */\n",
            "#ifndef QP_DATA_H\n#define QP_DATA_H\n",
            f"#define QP_NC {nc}\n#define QP_CASES {cases.shape[0]}\n",
            f"#define QP_P_NNZ {len(cols)}\n#define QP_A_NNZ {len(a_cols)}\n",
            f"#define QP_T_MIN {qp.torque_min!r}\n#define QP_T_MAX {qp.torque_max!r}\n",
            f"#define SEQ_INIT_REQUEST {seq.initial_request!r}f\n#define SEQ_INIT_MASS {seq.mass!r}f\n",
            f"#define SEQ_INIT_GEAR {seq.gear!r}f\n",
            _c_array("float", "qp_cases", cases, "{:.9e}"),
            _c_array("float", "seq_inputs", seq.inputs, "{:.9e}"),
            _c_array("float", "qp_k", qp.k, "{:.9e}"),
            _c_array("float", "qp_F_f", qp.F, "{:.9e}"),
            _c_array("double", "qp_F", qp.F),
            # Cholesky factor row-major (lower), with the reciprocal diagonal
            # so the solve multiplies instead of dividing.
            _c_array("float", "qp_L", L, "{:.9e}"),
            _c_array("float", "qp_L_inv_diag", 1.0 / np.diag(L), "{:.9e}"),
            _c_array("double", "qp_P_x", [upper[i, j] for i, j in cols]),
            _c_array("double", "qp_A_x", [qp.T[i, j] for i, j in a_cols]),
            "#endif\n"]
    path.write_text("".join(text))


def osqp_version() -> str:
    """Version of the installed ``osqp`` package (the code generator)."""
    import osqp

    return osqp.__version__


def osqp_codegen(qp: CondensedQp, folder: Path, eps: float) -> None:
    """OSQP 1.x embedded C (mode 2: vectors and matrices updatable) for the
    QP without constraints (prefix ``u_``) and with the motor limits
    (``c_``) into ``folder``; needs the ``osqp`` package."""
    import osqp
    import scipy.sparse as sp

    nc = qp.H.shape[0]
    P = sp.csc_matrix(np.triu(qp.H))
    q = np.zeros(nc)
    for prefix, A, lo, hi in (
        ("u_", sp.csc_matrix((0, nc)), np.zeros(0), np.zeros(0)),
        ("c_", sp.csc_matrix(qp.T), np.full(nc, qp.torque_min), np.full(nc, qp.torque_max)),
    ):
        solver = osqp.OSQP()
        solver.setup(P, q, A, lo, hi, eps_abs=eps, eps_rel=eps, verbose=False, polishing=False,
                     warm_starting=True)
        solver.codegen(str(folder), parameters="matrices", extension_name=None, prefix=prefix,
                       force_rewrite=True)


#: gcc flags of the peers: the loop's optimisation and FP contract (no FMA
#: fusion) so every row is compiled alike; OSQP's sources are compiled
#: without the loop's warning set (they are not ours).
PEER_CFLAGS = ("-std=c99", "-O2", "-ffp-contract=off")


def build_driver(folder: Path, with_osqp: bool = True, eps: float = 1e-6,
                 seq: "ClosedLoopSequence | None" = None) -> tuple[Path, str]:
    """Build ``c_step`` with the loop, the default map and the peers in ``folder``,
    fed ``seq`` (default :func:`closed_loop_sequence` of the default config).

    Returns
    -------
    (exe, osqp_status)
        ``osqp_status`` is ``""`` when the OSQP peers are built, else why not.
    """
    import shutil
    import subprocess

    from calib.config import load_config
    from calib.design import design_point
    from calib.sweep import map_dataset, sweep
    from codegen.render import render_map
    from firmware_sim.ecu.build import CFLAGS, stage_sources

    cfg = load_config()
    src = stage_sources(render_map(map_dataset(sweep(cfg))), folder)
    shutil.copy(Path(__file__).with_name("c_step.c"), src / "c_step.c")
    d = design_point(cfg)
    qp = condensed_qp(cfg, d.A, d.B, d.F0)
    write_header(qp, closed_loop_sequence(cfg) if seq is None else seq, src / "qp_data.h")
    loop_flags = [f for f in CFLAGS if f not in ("-fPIC", "-Wmissing-prototypes")]

    def cc(*args):
        subprocess.run(["gcc", *args], cwd=src, check=True, capture_output=True, text=True)

    cc(*loop_flags, "-c", "aj_loop.c", "thesis_van.c")
    objs = ["aj_loop.o", "thesis_van.o"]
    status, defines, incs = "", ["-DBENCH_QP"], []
    if with_osqp:
        try:
            import osqp  # noqa: F401
        except ImportError:
            status = "osqp (PyPI) not installed: no code generator"
        if not status:
            gen = src / "osqp_gen"
            osqp_codegen(qp, gen, eps)
            osqp_incs = ["-Iosqp_gen", "-Iosqp_gen/inc/public", "-Iosqp_gen/inc/private"]
            lib = sorted(p.relative_to(src).as_posix() for p in (gen / "src").glob("*.c"))
            lib += ["osqp_gen/u_workspace.c", "osqp_gen/c_workspace.c"]
            try:
                for f in lib:
                    cc(*PEER_CFLAGS, *osqp_incs, "-c", f, "-o", f[:-2] + ".o")
            except subprocess.CalledProcessError as exc:
                # The row says why; the other peers are still built.
                first = (exc.stderr or "").strip().splitlines()[:1]
                status = f"gcc failed on OSQP's generated code: {first[0] if first else exc}"
            else:
                objs += [f[:-2] + ".o" for f in lib]
                incs = osqp_incs
                defines.append("-DBENCH_OSQP")
    # The driver itself: the loop's warnings, except those OSQP's headers trip.
    drv_flags = [f for f in loop_flags if f not in ("-Wconversion", "-Wpedantic", "-Wdouble-promotion")]
    cc(*drv_flags, *defines, *incs, "-o", "c_step", "c_step.c", *objs, "-lm")
    return src / "c_step", status


def driver_args(mode: str, n: int, how: str, eps: float = 1e-6, check: int = 0) -> list:
    """``c_step`` arguments (see its header comment); ``check`` 0 keeps OSQP's check_termination."""
    return [mode, str(n), how, repr(eps), str(check)]


def first_moves(exe: Path, mode: str, n: int, eps: float = 1e-6, check: int = 0) -> np.ndarray:
    """First move (N m) of every step of ``c_step MODE n print EPS CHECK``."""
    import subprocess

    out = subprocess.run([str(exe), *driver_args(mode, n, "print", eps, check)], check=True, capture_output=True,
                         text=True).stdout.split()
    return np.array([float(v) for v in out[:n]])


#: Tolerances tried for OSQP (eps_abs = eps_rel), loosest first.
EPS_LADDER = (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)
#: OSQP check_termination values tried (iterations between termination
#: checks; 25 is OSQP's default): with a warm start from the previous sample
#: a solve needs a few iterations, so checking every 25 wastes most of them.
CHECK_LADDER = (1, 2, 5, 10, 25)


def choose_eps(exe: Path, references: dict, accuracy: float, check: int = 0) -> tuple[float, dict]:
    """Loosest OSQP tolerance of :data:`EPS_LADDER` whose first moves are all
    within ``accuracy`` (N m) of ``references`` ({mode: first moves}).

    Returns
    -------
    (eps, errors)
        ``errors[mode]`` is the largest first-move error at ``eps``, N m; eps
        is the tightest tried if none is accurate enough.
    """
    for eps in EPS_LADDER:
        errors = {m: float(np.abs(first_moves(exe, m, ref.size, eps, check) - ref).max())
                  for m, ref in references.items()}
        if max(errors.values()) <= accuracy:
            break
    return eps, errors


#: check_termination when valgrind is absent (no instruction counts to choose
#: by): OSQP's own default, a fixed setting that no measurement of ours chose.
FALLBACK_CHECK = 25


def osqp_errors(exe: Path, references: dict, eps: float, check: int) -> dict:
    """Largest first-move error (N m) of every mode of ``references``
    ({mode: first moves}) with OSQP at ``eps`` and ``check``."""
    return {m: float(np.abs(first_moves(exe, m, ref.size, eps, check) - ref).max()) for m, ref in references.items()}


def tune_osqp(exe: Path, references: dict, accuracy: float, instructions=None, checks=CHECK_LADDER,
              loosest_only: bool = False) -> dict:
    """OSQP's settings by a deterministic criterion: of every pair of
    ``checks`` x :data:`EPS_LADDER` whose first moves are all within
    ``accuracy`` (N m) of ``references``, the one with the fewest instructions
    summed over the modes.

    Parameters
    ----------
    exe : Path
        The ``c_step`` driver.
    references : dict
        ``{mode: exact first moves (N m)}``, one per sample of the sequence.
    accuracy : float
        Largest first-move error allowed, N m (the float law's own).
    instructions : callable, optional
        ``instructions(check, eps) -> {mode: instructions per step}``
        (callgrind, exact); None without valgrind: then check_termination is
        :data:`FALLBACK_CHECK` with its loosest accurate tolerance.
    checks : sequence of int
        check_termination values tried.
    loosest_only : bool
        Count only each check's loosest accurate tolerance (a smoke run).

    Returns
    -------
    dict
        ``check``, ``eps``, ``errors`` ({mode: N m}), ``instructions``
        ({mode: per step} or None), ``accurate`` (bool), ``criterion`` (str)
        and ``candidates``: every pair tried with its largest error and, where
        counted, its instructions (the evidence of the choice).
    """
    candidates = []
    for check in (FALLBACK_CHECK,) if instructions is None else checks:
        counted = False
        for eps in EPS_LADDER:
            errors = osqp_errors(exe, references, eps, check)
            cand = {"check": check, "eps": eps, "max_error": max(errors.values()), "errors": errors,
                    "accurate": max(errors.values()) <= accuracy, "instructions": None}
            if cand["accurate"] and instructions is not None and not (loosest_only and counted):
                cand["instructions"] = instructions(check, eps)
                counted = True
            candidates.append(cand)
    counted = [c for c in candidates if c["instructions"] is not None]
    if counted:
        # Fewest instructions; ties (none expected: counts are exact) to the looser tolerance, then the lower check.
        best = min(counted, key=lambda c: (sum(c["instructions"].values()), -c["eps"], c["check"]))
        criterion = "fewest callgrind instructions over the OSQP modes among the accurate pairs"
    else:
        accurate = [c for c in candidates if c["accurate"]]
        # No count (no valgrind), or no accurate pair: the loosest accurate, else the most accurate.
        best = (accurate[0] if accurate else min(candidates, key=lambda c: (c["max_error"], c["check"])))
        criterion = (f"valgrind absent: check_termination {FALLBACK_CHECK} (OSQP's default), " if instructions is None
                     else "") + ("the loosest accurate tolerance" if accurate else
                                 "no pair reaches the accuracy: the most accurate")
    table = [{k: c[k] for k in ("check", "eps", "max_error", "accurate")}
             | {"instructions": None if c["instructions"] is None else sum(c["instructions"].values())}
             for c in candidates]
    return {"check": best["check"], "eps": best["eps"], "errors": best["errors"],
            "instructions": best["instructions"], "accurate": best["accurate"], "criterion": criterion,
            "candidates": table}
