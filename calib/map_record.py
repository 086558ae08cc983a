"""The map record: the one field table of a grid point (``aj_point_t``).

Every grid point of a map is one record of :data:`POINT_LEN` reals: the
fields of :data:`RECORD_FIELDS` in that order, then zeros. The table is the
only definition of the layout. Code generation renders the C offsets
(``AJ_POINT_LEN``, ``AJ_P_<NAME>`` in ``aj_record.h``), the record
initialisers and the A2L structure from it; the Python spec loop, the
implicit MPC and the ctypes binding read their indices from it.

What a record holds depends on the controller only through the feedback
fields ``K`` and ``gamma``: :mod:`calib.controllers` says which design table
(or constant) they come from; :func:`pack_records` takes the controller's
:class:`~calib.map_dataset.MapTables`, which already holds them.

Changing the table changes the loop's ABI: bump ``AJ_ABI_VERSION``
(``firmware_sim/ecu/c/aj_loop.h``) with it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from math import prod

import numpy as np

__all__ = ["POINT_LEN", "Component", "RecordField", "RECORD_FIELDS", "FIELD", "RECORD_USED", "pack_records"]

#: Reals per record: the loop blends the four corners of a cell 16 wide.
POINT_LEN = 16


@dataclass(frozen=True)
class Component:
    """One real of a field, as a calibration tool shows it.

    Attributes
    ----------
    name : str
        Component name (A2L ``STRUCTURE_COMPONENT``), e.g. ``"K0"``.
    unit : str
        SI unit, ``"-"`` when dimensionless.
    description : str
        One line.
    label : str, optional
        Name in the comment of the C record initialiser (default ``name``);
        ``{table}`` stands for the design table the field is read from.
    """

    name: str
    unit: str
    description: str
    label: str | None = None

    def c_label(self, table: str) -> str:
        """The label in the C initialiser comment of a record read from ``table``."""
        return (self.label or self.name).format(table=table)


@dataclass(frozen=True)
class RecordField:
    """One field of the record.

    Attributes
    ----------
    name : str
        Field name; the C offset is ``AJ_P_<NAME>`` (upper case).
    table : str
        Attribute of :class:`~calib.map_dataset.MapTables` the values come
        from (``K`` and ``gamma``: the controller's, see
        :mod:`calib.controllers`).
    shape : tuple of int
        Trailing shape of that table after ``[mass][gear]``; stored row-major.
    description : str
        What the field is (one line).
    c_units : str or None
        Units as the C comments list them (None: not listed).
    components : tuple of Component
        One per real, in memory order.
    bounds : (float, float)
        The plausible band of every value of the field: ``aj_init`` refuses a
        map with a value outside it (``AJ_P_LO_INIT`` / ``AJ_P_HI_INIT`` of
        ``aj_record.h``), the sweep's ``map_bands`` check fails, and the A2L
        gives it as the limits a calibration tool enforces.
    offset : int
        Index of the first real in the record (set by the layout).
    """

    name: str
    table: str
    shape: tuple
    description: str
    c_units: str | None
    components: tuple
    bounds: tuple = (-1e30, 1e30)
    offset: int = 0

    @property
    def length(self) -> int:
        """Reals the field occupies."""
        return prod(self.shape)

    @property
    def index(self):
        """Index (int) or slice of the field in a record."""
        return self.offset if self.shape == () else slice(self.offset, self.offset + self.length)


def _lay_out(*fields: RecordField) -> tuple:
    """The fields with consecutive offsets from 0; refuses a record longer than POINT_LEN."""
    out, offset = [], 0
    for f in fields:
        if len(f.components) != f.length:
            raise ValueError(f"record field {f.name}: {len(f.components)} components for shape {f.shape}")
        out.append(replace(f, offset=offset))
        offset += f.length
    if offset > POINT_LEN:
        raise ValueError(f"record fields take {offset} reals, more than POINT_LEN = {POINT_LEN}")
    return tuple(out)


#: The record, in memory order (offsets follow from the order).
RECORD_FIELDS = _lay_out(
    # The bands are wide: they hold every design of every plausible vehicle
    # and sample time (1e-4 s to 1 s), and refuse what no design gives (a
    # steady twist of 1e37 rad per N m, a negative approach speed).
    RecordField("A", "A", (2, 2), "discrete state matrix", "-, s, 1/s, -", (
        Component("A00", "-", "discrete state matrix A[0][0]"),
        Component("A01", "s", "discrete state matrix A[0][1]"),
        Component("A10", "1/s", "discrete state matrix A[1][0]"),
        Component("A11", "-", "discrete state matrix A[1][1]")), bounds=(-1e4, 1e4)),
    RecordField("B", "B", (2,), "input vector", "rad/N m, rad/s/N m", (
        Component("B0", "rad/(N m)", "input vector B[0]"),
        Component("B1", "rad/(s N m)", "input vector B[1]")), bounds=(-1.0, 1.0)),
    RecordField("F0", "F0", (2,), "reference gain (I - A)^-1 B", "rad/N m, rad/s/N m", (
        Component("F0_0", "rad/(N m)", "reference gain (I - A)^-1 B [0]"),
        Component("F0_1", "rad/(s N m)", "reference gain (I - A)^-1 B [1]")), bounds=(-1.0, 1.0)),
    RecordField("K", "K", (2,), "feedback gain on r - xh", "N m/rad, N m s/rad", (
        Component("K0", "N m/rad", "feedback gain on the shaft twist error", "{table}_0"),
        Component("K1", "N m s/rad", "feedback gain on the twist rate error", "{table}_1")), bounds=(-1e7, 1e7)),
    RecordField("L", "L", (2,), "observer gain, PREDICTOR form (Eq. 45)", "s, - (predictor form)", (
        Component("L0", "s", "observer gain L[0], predictor form (Eq. 45)"),
        Component("L1", "-", "observer gain L[1], predictor form (Eq. 45)")), bounds=(-1e4, 1e4)),
    RecordField("gamma", "gamma", (), "filter constant, pole 1 + gamma", None, (
        Component("gamma", "-", "filter constant, pole 1 + gamma (-1 in the LQR map)"),), bounds=(-2.0, 0.0)),
    RecordField("lash_gain", "lash_gain", (), "traversal speed gain i J_m / ts (empc_lash)", "N m s/rad", (
        Component("lash_gain", "N m s/rad", "empc_lash: motor torque per rad/s of relative speed in one sample"),),
        bounds=(1e-3, 1e6)),
    RecordField("lash_speed", "lash_speed", (), "largest approach speed (empc_lash)", "rad/s", (
        Component("lash_speed", "rad/s", "empc_lash: largest approach speed, impact_torque_max / sqrt(k J_eq)"),),
        bounds=(1e-3, 100.0)),
    RecordField("lash_rate", "lash_rate", (), "approach speed per sqrt(N m) of request (empc_lash)",
                "rad/s/sqrt(N m)", (
        Component("lash_rate", "rad/(s sqrt(N m))", "empc_lash: approach speed per square root of the request"),),
        bounds=(1e-5, 100.0)),
)

#: Field by name.
FIELD = {f.name: f for f in RECORD_FIELDS}
#: Reals in use; the rest of the record, up to POINT_LEN, is zero padding.
RECORD_USED = sum(f.length for f in RECORD_FIELDS)


def pack_records(tables, pad: bool = True) -> np.ndarray:
    """Every grid point's record, ``(n_mass, n_gear, POINT_LEN)`` float64.

    Parameters
    ----------
    tables : MapTables
        ``MapDataset.tables(controller)``: the record set of one controller.
    pad : bool
        Append the zero padding (default); False gives ``(..., RECORD_USED)``,
        the reals a loop reads.
    """
    grid = np.shape(tables.gamma)
    parts = [np.asarray(getattr(tables, f.table), dtype=float).reshape(grid + (f.length,)) for f in RECORD_FIELDS]
    if pad:
        parts.append(np.zeros(grid + (POINT_LEN - RECORD_USED,)))
    return np.concatenate(parts, axis=-1)
