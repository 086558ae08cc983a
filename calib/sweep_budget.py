"""Up-front estimate of a sweep's work and memory, with documented limits.

A 10000 x 10000 grid, or horizons of 1000 samples, would otherwise run until
the machine gives up. The estimate is computed from the config alone, before
any design, and the sweep refuses above the limits unless told otherwise
(``calib sweep|simulate|verify --allow-large``).

The model (counted from :func:`calib.empc.empc_gains`, rounded up):

* work per grid point, in multiply-adds: ``4 Np Nc^2 + 16 Np Nc + Nc^3``
  (Hessian, its solve and the prediction matrices) plus ``5e5`` for the
  rest (matrix exponential, Riccati doubling, observer, eigenvalues, the
  cell-midpoint check); about 1e-9 s each on the 2-core machine the README
  figures come from;
* memory: the temporaries of one chunk of points designed together,
  ``16 (6 Np Nc + 2 Nc^2 + 30 Np) + 4000`` bytes per point, plus
  :data:`RESULT_BYTES_PER_POINT` per grid point for the design arrays,
  the midpoint check and the rendered C and JSON text.
"""

from __future__ import annotations

from dataclasses import dataclass

from calib.errors import ConfigError

__all__ = ["SweepBudget", "sweep_budget", "check_sweep_budget", "MAX_WORK", "MAX_BYTES",
           "CHUNK_BYTES", "RESULT_BYTES_PER_POINT"]

#: Refuse above this many estimated multiply-adds (a few minutes here).
MAX_WORK = 2e11
#: Refuse above this estimated peak memory, bytes (2 GiB).
MAX_BYTES = 2 * 2**30
#: Temporaries of one chunk of points designed together, bytes.
CHUNK_BYTES = 256 * 2**20
#: Memory kept per grid point until the files are written, bytes.
RESULT_BYTES_PER_POINT = 4096
#: Most points designed in one vectorised chunk (keeps them in cache).
MAX_CHUNK_POINTS = 2000


@dataclass(frozen=True)
class SweepBudget:
    """Estimated cost of sweeping a config.

    Attributes
    ----------
    points : int
        Grid points.
    chunk_rows : int
        Mass rows designed together in one vectorised call.
    work : float
        Multiply-adds, about.
    bytes : float
        Peak memory, bytes, about.
    """

    points: int
    chunk_rows: int
    work: float
    bytes: float


def sweep_budget(config) -> SweepBudget:
    """The estimate for ``config`` (see the module docstring for the model)."""
    ctl = config.controller
    n_m, n_g = config.grid.mass_values().size, config.grid.gear_values().size
    Np, Nc = ctl.Np, ctl.Nc
    temp = 16.0 * (6 * Np * Nc + 2 * Nc**2 + 30 * Np) + 4000.0
    chunk_points = int(max(1, min(MAX_CHUNK_POINTS, CHUNK_BYTES // temp)))
    rows = max(1, chunk_points // n_g)
    points = n_m * n_g
    work = points * (4.0 * Np * Nc**2 + 16.0 * Np * Nc + Nc**3 + 5e5)
    peak = min(rows, n_m) * n_g * temp + points * RESULT_BYTES_PER_POINT
    return SweepBudget(points, rows, work, peak)


def check_sweep_budget(config, allow_large: bool = False) -> SweepBudget:
    """The estimate, or a ConfigError naming the fields when it is over a limit.

    Parameters
    ----------
    config : Config
    allow_large : bool
        Skip the limits (the estimate is still returned).

    Raises
    ------
    ConfigError
        One line per exceeded limit, naming ``grid.mass``, ``grid.gear_ratio``,
        ``controller.Np``, ``controller.Nc``, the estimate and the limit.
    """
    b = sweep_budget(config)
    if allow_large:
        return b
    what = (f"{config.grid.mass_values().size} x {config.grid.gear_values().size} grid "
            f"(grid.mass, grid.gear_ratio) at controller.Np {config.controller.Np}, "
            f"controller.Nc {config.controller.Nc}")
    problems = []
    if b.work > MAX_WORK:
        problems.append(f"{what}: about {b.work:.2g} multiply-adds (~{b.work * 1e-9:.0f} s), above the limit "
                        f"{MAX_WORK:.0e}: shrink the grid or horizons, or pass --allow-large")
    if b.bytes > MAX_BYTES:
        problems.append(f"{what}: about {b.bytes / 2**30:.3g} GiB of memory, above the limit "
                        f"{MAX_BYTES / 2**30:g} GiB: shrink the grid or horizons, or pass --allow-large")
    if problems:
        raise ConfigError(problems)
    return b
