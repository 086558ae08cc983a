"""The map dataset: what ``calib sweep`` computed and a map sidecar holds.

One typed value, :class:`MapDataset`, travels from the sweep to code
generation (``codegen``), to the loops (``firmware_sim``) and back from a
sidecar (``codegen.sidecar.load_sidecar``, the only reader). The loop's view
of it for one controller is :class:`MapTables`, obtained only through
:meth:`MapDataset.tables`.

Index order of every per-point array: ``[mass][gear_ratio]`` then the
array's own indices (``A`` [2][2]; ``B``, ``F0``, ``K``, ``L``, ``K_lqr`` [2]).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from calib.sidecar_values import checked_array

from calib.config import Config
from calib.controllers import controller_gains

__all__ = ["TABLE_KEYS", "RADIUS_KEYS", "SCALAR_KEYS", "SIDECAR_KEYS", "MapScalars", "MapTables", "MapDataset",
           "ROUNDING_TOLERANCE", "rounding_difference"]

#: Per-point design tables, in sidecar order.
TABLE_KEYS = ("A", "B", "F0", "K", "gamma", "L", "K_lqr", "lash_gain", "lash_speed", "lash_rate")
#: Per-point closed-loop spectral radii written next to the tables.
RADIUS_KEYS = ("cl_radius_empc", "cl_radius_lqr")
#: Trailing shape of each per-point array (after [mass][gear]).
#: Top-level keys of a sidecar (besides ``tool_version`` and ``hash``).
SIDECAR_KEYS = ("config", "axes", *TABLE_KEYS, *RADIUS_KEYS, "scalars", "verification", "name")
_POINT_SHAPES = {"A": (2, 2), "B": (2,), "F0": (2,), "K": (2,), "gamma": (), "L": (2,), "K_lqr": (2,),
                 "lash_gain": (), "lash_speed": (), "lash_rate": (),
                 "cl_radius_empc": (), "cl_radius_lqr": ()}


@dataclass(frozen=True)
class MapScalars:
    """Scalars the loop needs next to the tables.

    Attributes
    ----------
    ts : float
        Sample time the tables were designed for, s.
    torque_min, torque_max : float
        Motor torque limits, N m.
    K_ff : float
        Feedforward rate gain (Eq. 21), N m^0.5/s.
    d_min : float
        Floor of ``|d|`` in the rate limit, N m.
    mass_min, mass_max : float
        Plausible band of the mass input, kg (``ecu.mass_plausible``):
        outside it the input is faulty.
    gear_min, gear_max : float
        Plausible band of the gear-ratio input, - (``ecu.gear_plausible``).
    lash_alpha : float
        Half backlash gap the map assumes, rad (``vehicle.alpha``).
    lash_margin : float
        Half width of the approach band before any gap was measured,
        ``2 size_tolerance alpha``, rad (``lash.size_tolerance``).
    lash_torque : float
        Traversal torque bound, N m (``lash.traversal_torque``).
    lash_detect : float
        Contact-detection threshold, N m (``lash.contact_torque``).
    lash_alpha_min, lash_alpha_max : float
        Plausible band of the half gap, rad (``lash.plausible`` x ``alpha``).
    lash_early : float
        Early-zone speed factor, - (``lash.early_ratio``).
    lash_zone : float
        Early zone depth per unit of approach margin, -.
    lash_filter : float
        Gain of the contact detector's filter per sample, -.
    lash_learn : float
        Weight of a measured gap on the learnt size, -.
    lash_side : float
        Motor torque whose twist makes the contact side known, N m.
    lash_floor : float
        Smallest request the approach speed is computed for, N m.
    lash_confirm : float
        Samples that twist must stand (a whole number).
    lash_timeout : float
        Longest gap phase, samples (a whole number; :func:`calib.lash.gap_time_bound`).
    """

    ts: float
    torque_min: float
    torque_max: float
    K_ff: float
    d_min: float
    mass_min: float
    mass_max: float
    gear_min: float
    gear_max: float
    lash_alpha: float
    lash_margin: float
    lash_torque: float
    lash_detect: float
    lash_alpha_min: float
    lash_alpha_max: float
    lash_early: float
    lash_zone: float
    lash_filter: float
    lash_learn: float
    lash_side: float
    lash_floor: float
    lash_confirm: float
    lash_timeout: float

    @classmethod
    def from_config(cls, config: Config, lash_rate) -> "MapScalars":
        """The scalars a map designed from ``config`` carries (``lash_rate``: its
        ``lash_rate`` table, rad/s per sqrt(N m), which bounds the gap phase)."""
        from calib.lash import lash_scalars

        bands = config.plausible_bands()
        return cls(ts=config.controller.ts, torque_min=config.motor.torque_min, torque_max=config.motor.torque_max,
                   K_ff=config.feedforward.K_ff, d_min=config.feedforward.d_min,
                   mass_min=bands["mass"][0], mass_max=bands["mass"][1],
                   gear_min=bands["gear_ratio"][0], gear_max=bands["gear_ratio"][1],
                   **lash_scalars(config, lash_rate))


#: Keys of the sidecar's ``scalars`` object, in order.
SCALAR_KEYS = tuple(f.name for f in fields(MapScalars))
#: Scalars added after the first sidecars with ``lash_*`` scalars (ABI 4): a
#: sidecar without them gets them from its config.
_LATER_SCALARS = ("lash_alpha_min", "lash_alpha_max", "lash_early", "lash_zone", "lash_filter", "lash_learn",
                  "lash_side", "lash_floor", "lash_confirm", "lash_timeout")


@dataclass(frozen=True)
class MapTables:
    """Calibration tables of one controller, as the ECU loop reads them (float64).

    Attributes
    ----------
    mass_axis, gear_axis : ndarray
        Breakpoints, kg and -.
    A (n_m, n_g, 2, 2), B, F0, K, L (n_m, n_g, 2), gamma, lash_gain, lash_speed, lash_rate (n_m, n_g) : ndarray
        ``K`` and ``gamma`` are the controller's (see
        :func:`calib.controllers.controller_gains`: an LQR map has the LQR
        gain and ``gamma = -1``).
    scalars : MapScalars
        The map's scalars (sample time, limits, plausible bands).
    """

    mass_axis: np.ndarray
    gear_axis: np.ndarray
    A: np.ndarray
    B: np.ndarray
    F0: np.ndarray
    K: np.ndarray
    gamma: np.ndarray
    L: np.ndarray
    lash_gain: np.ndarray
    lash_speed: np.ndarray
    lash_rate: np.ndarray
    scalars: MapScalars


@dataclass(frozen=True)
class MapDataset:
    """A complete map: resolved config, axes, per-point tables, scalars, verification.

    Attributes
    ----------
    name : str
        Calibration name (a C identifier).
    tool_version : str
        ``calib`` version that computed the tables.
    config : Config
        The resolved configuration the map was designed from.
    mass_axis, gear_axis : ndarray
        Breakpoints, kg and -.
    A, B, F0, K, gamma, L, K_lqr, lash_gain, lash_speed, lash_rate : ndarray
        Design tables (:data:`TABLE_KEYS`), see :class:`calib.design.Design`.
    cl_radius_empc, cl_radius_lqr : ndarray
        Closed-loop spectral radii at the grid points, -.
    scalars : MapScalars
    verification : dict
        The sweep's verification record (``passed``, ``allow_unstable``,
        ``stability_margin``, ``worst_*``, midpoint radii, ``violations``), as
        written in the sidecar.
    hash : str or None
        SHA-256 content hash when the dataset was read from a sidecar; None
        for a dataset computed in this process (``codegen`` computes it).
    feedforward_law : dict or None
        The optimal-feedforward law at every grid point
        (:mod:`calib.feedforward_map`), in maps of ``feedforward.kind:
        optimal``; None otherwise (and the sidecar has no such key).
    """

    name: str
    tool_version: str
    config: Config
    mass_axis: np.ndarray
    gear_axis: np.ndarray
    A: np.ndarray
    B: np.ndarray
    F0: np.ndarray
    K: np.ndarray
    gamma: np.ndarray
    L: np.ndarray
    K_lqr: np.ndarray
    lash_gain: np.ndarray
    lash_speed: np.ndarray
    lash_rate: np.ndarray
    cl_radius_empc: np.ndarray
    cl_radius_lqr: np.ndarray
    scalars: MapScalars
    verification: dict
    hash: str | None = None
    feedforward_law: dict | None = None

    @property
    def passed(self) -> bool:
        """True when the map passed verification when it was swept."""
        return bool(self.verification["passed"])

    def tables(self, controller: str = "empc") -> MapTables:
        """The loop's tables for ``controller`` (the only way to get them).

        Parameters
        ----------
        controller : str
            ``"lqr"`` gives the LQR gains with ``gamma = -1``; every other
            controller (``none``, ``ff``, ``empc``, ``impc``) the eMPC tables.
        """
        gains = controller_gains(self, controller)
        return MapTables(mass_axis=self.mass_axis, gear_axis=self.gear_axis, A=self.A, B=self.B, F0=self.F0,
                         K=gains.K, gamma=gains.gamma, L=self.L, lash_gain=self.lash_gain,
                         lash_speed=self.lash_speed, lash_rate=self.lash_rate, scalars=self.scalars)

    def as_dict(self) -> dict:
        """The sidecar content without ``hash`` (arrays as ndarray), in file order."""
        return {
            "name": self.name,
            "tool_version": self.tool_version,
            "config": self.config.resolved(),
            "axes": {"mass": self.mass_axis, "gear_ratio": self.gear_axis},
            **{key: getattr(self, key) for key in TABLE_KEYS + RADIUS_KEYS},
            "scalars": asdict(self.scalars),
            **({} if self.feedforward_law is None else {"feedforward_law": self.feedforward_law}),
            "verification": self.verification,
        }

    @classmethod
    def from_dict(cls, data: dict, config: Config, source: str = "map") -> "MapDataset":
        """A dataset from sidecar content (already JSON-decoded), checking every shape.

        Parameters
        ----------
        data : dict
            Keys as written by :meth:`as_dict` (plus ``hash``).
        config : Config
            ``data["config"]`` parsed.
        source : str
            Named in error messages.

        Raises
        ------
        ValueError
            Naming the first missing key or the first array of the wrong
            shape or with a non-finite value.
        """
        missing = [k for k in SIDECAR_KEYS if k not in data]
        if missing:
            raise ValueError(f"{source}: not a map sidecar: missing {', '.join(missing)}")

        def array(value, where, shape):
            return checked_array(value, where, shape, source)

        axes = data["axes"] if isinstance(data["axes"], dict) else {}
        axis = {}
        for key in ("mass", "gear_ratio"):
            a = array(axes.get(key, []), f"axes.{key}", None)
            if a.size < 2 or not np.all(np.diff(a) > 0):
                raise ValueError(f"{source}: axes.{key} must hold at least 2 strictly increasing breakpoints")
            axis[key] = a
        grid = (axis["mass"].size, axis["gear_ratio"].size)
        arrays = {k: array(data[k], k, grid + _POINT_SHAPES[k]) for k in TABLE_KEYS + RADIUS_KEYS}
        scal = data["scalars"] if isinstance(data["scalars"], dict) else {}
        missing = [k for k in SCALAR_KEYS if k not in scal]
        if missing and set(missing) <= set(_LATER_SCALARS):
            # A sidecar of an earlier version: the scalars added since follow from its config.
            from calib.lash import lash_scalars

            scal = {**lash_scalars(config, arrays["lash_rate"]), **scal}
            missing = []
        if missing:
            raise ValueError(f"{source}: scalars: missing {', '.join(missing)}")
        scalars = MapScalars(**{k: float(array(scal[k], f"scalars.{k}", ())) for k in SCALAR_KEYS})
        if not isinstance(data["verification"], dict) or "passed" not in data["verification"]:
            raise ValueError(f"{source}: verification is not a verification record")
        law = None
        if "feedforward_law" in data:
            from calib.feedforward_map import parse_law_map

            if config.feedforward.kind != "optimal":
                raise ValueError(f"{source}: feedforward_law: present, but the map's config says feedforward.kind "
                                 f"{config.feedforward.kind} (only an optimal map holds a law)")
            law = parse_law_map(data["feedforward_law"], grid, source)
        return cls(name=str(data["name"]), tool_version=str(data.get("tool_version", "")), config=config,
                   mass_axis=axis["mass"], gear_axis=axis["gear_ratio"], **arrays, scalars=scalars,
                   verification=data["verification"], hash=data.get("hash"), feedforward_law=law)


#: Largest difference, relative to each table's largest magnitude, that
#: sweeps of the same input may show on another build of the numerical
#: libraries or another CPU (BLAS/LAPACK kernels round in another order):
#: observed up to 1.3e-14; any change of code or config moves the tables by
#: far more. Used by ``calib sweep --check``.
ROUNDING_TOLERANCE = 1e-12
#: Sidecar content that must match exactly (inputs and identity, not results).
_EXACT_KEYS = ("name", "tool_version", "config", "axes", "scalars")


def rounding_difference(a: MapDataset, b: MapDataset) -> float:
    """How far the computed values of two maps of the same input are apart.

    Parameters
    ----------
    a, b : MapDataset

    Returns
    -------
    float
        The largest difference of any table, radius or verification number,
        relative to the largest magnitude of its array (so a component that
        is a rounding residue of zero is compared on the table's scale);
        ``inf`` when the inputs (:data:`_EXACT_KEYS`), a shape, or any
        non-numeric verification entry differ.
    """
    da, db = a.as_dict(), b.as_dict()
    if any(_plain(da[k]) != _plain(db[k]) for k in _EXACT_KEYS):
        return float("inf")
    if ("feedforward_law" in da) != ("feedforward_law" in db):
        return float("inf")
    worst = 0.0
    for key in (*TABLE_KEYS, *RADIUS_KEYS, "verification", *(("feedforward_law",) if "feedforward_law" in da else ())):
        worst = max(worst, _relative_difference(da[key], db[key]))
    return worst


def _plain(x):
    """``x`` with arrays as nested lists (comparable with ``==``)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (np.ndarray, list, tuple)):
        return [_plain(v) for v in x]
    return x.item() if isinstance(x, np.generic) else x


def _relative_difference(x, y) -> float:
    if isinstance(x, dict) or isinstance(y, dict):
        if not (isinstance(x, dict) and isinstance(y, dict)) or x.keys() != y.keys():
            return float("inf")
        return max((_relative_difference(x[k], y[k]) for k in x), default=0.0)
    if isinstance(x, (bool, str, type(None))) or isinstance(y, (bool, str, type(None))):
        return 0.0 if _plain(x) == _plain(y) else float("inf")
    try:
        ax, ay = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    except (TypeError, ValueError):
        return 0.0 if _plain(x) == _plain(y) else float("inf")
    if ax.shape != ay.shape:
        return float("inf")
    if ax.size == 0:
        return 0.0
    diff = float(np.max(np.abs(ax - ay)))
    if diff == 0.0:
        return 0.0
    scale = float(np.max(np.abs(ax)))
    return diff / scale if scale > 0.0 else float("inf")
