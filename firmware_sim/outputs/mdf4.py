"""MDF4 measurement file of a simulation run (``traces.mf4``), written with asammdf.

One channel group per controller (acquisition name = the controller), every
CSV signal as a float64 channel with its unit and a comment, over the
group's master channel (s). Channel names are unique in the file,
``<controller>.<signal>`` (:func:`channel_name`: ``empc.shaft_torque``, the
master ``empc.time``), so a reader finds a channel by name alone
(``MDF.get("empc.shaft_torque")``, no group index). The file comment names the scenario, the
map and its content hash. The file is deterministic: the header and the one
file-history block carry a fixed time stamp (1970-01-01 UTC, the scenario's
own time starts at 0), not the time of writing.
"""

from __future__ import annotations

import io
from datetime import datetime, timezone

import numpy as np

from firmware_sim.closed_loop.simulate import SIGNALS

__all__ = ["SIGNAL_COMMENTS", "MASTER", "channel_name", "traces_mf4"]

#: Channel comments, one per logged signal (keys of :data:`firmware_sim.closed_loop.simulate.SIGNALS`).
SIGNAL_COMMENTS = {
    "request": "driver torque request d, zero-order hold (applied from t on)",
    "d_ff": "feedforward torque d_ff: the rate-limited request (Eq. 21), zero-order hold",
    "motor_torque": "motor torque command applied to the plant, zero-order hold",
    "shaft_torque": "half-shaft torque T_s = k (theta_d - theta_b) + c (dtheta_d - dtheta_b)",
    "theta_d": "shaft twist on the wheel side, theta_m / i - theta_w (Eq. 2)",
    "theta_b": "backlash position, in [-alpha, +alpha] (alpha = half gap)",
    "omega_m": "motor speed",
    "omega_w": "wheel speed",
    "accel": "vehicle acceleration",
    "mode": "backlash mode: -1 negative contact, 0 in the gap, +1 positive contact",
    "u": "ECU loop: feedback torque applied (after anti-windup), held over the sample",
    "xh_theta_d": "ECU loop: observer estimate of the shaft twist, held over the sample",
    "xh_dtheta_d": "ECU loop: observer estimate of the twist rate, held over the sample",
    "flags": "ECU loop: AJ_FLAG_* bits (0x01 fault, 0x02 mass clipped, 0x04 gear clipped, 0x08 request clipped, "
             "0x10 saturated; aj_loop.h), held over the sample",
    "ecu_mass": "ECU loop: scheduling mass after clipping to the map's axis, held over the sample",
    "ecu_gear": "ECU loop: scheduling gear ratio after clipping to the map's axis, held over the sample",
    "ecu_omega_m": "ECU loop: motor speed it read (the sensor model's output), held over the sample",
    "ecu_omega_w": "ECU loop: wheel speed it read (the sensor model's output), held over the sample",
}

_EPOCH = datetime(1970, 1, 1, tzinfo=timezone.utc)
#: Signal part of each group's master (time) channel name.
MASTER = "time"
#: MDF4 sync type of a time master channel.
_SYNC_TIME = 1


def channel_name(controller: str, signal: str) -> str:
    """Name of ``signal`` (a CSV column, or :data:`MASTER`) in the group of ``controller``: ``controller.signal``."""
    return f"{controller}.{signal}"



def traces_mf4(results: dict, scenario: str, map_name: str, map_hash: str, tool_version: str,
               vehicle: int = 0) -> bytes:
    """The MDF4 file of one run, as bytes.

    Parameters
    ----------
    results : dict
        Controller name -> :class:`firmware_sim.closed_loop.simulate.SimResult`, in the
        order the channel groups are written.
    scenario, map_name, map_hash, tool_version : str
        Written in the file comment (and the file history).
    vehicle : int
        Which vehicle of a batch (the CSV files hold vehicle 0).
    """
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import FileHistory

    mdf = MDF(version="4.10")
    mdf.header.start_time = _EPOCH
    mdf.header.comment = (f"calib simulate: scenario {scenario}; map {map_name}, content hash {map_hash}; "
                          f"controllers {', '.join(results)}")
    history = FileHistory()
    history.abs_time = 0
    history.tz_offset = 0
    history.daylight_save_time = 0
    history.comment = ("<FHcomment>\n<TX>created by calib simulate</TX>\n<tool_id>calib</tool_id>\n"
                       f"<tool_vendor>antijerk-calib</tool_vendor>\n<tool_version>{tool_version}</tool_version>\n"
                       "</FHcomment>")
    mdf.file_history.append(history)
    for ctl, res in results.items():
        t = np.asarray(res.t, dtype=float)
        master = (channel_name(ctl, MASTER), _SYNC_TIME)
        signals = [Signal(np.ascontiguousarray(res.signals[k][:, vehicle], dtype=float), t,
                          name=channel_name(ctl, k), unit=u, comment=SIGNAL_COMMENTS[k], master_metadata=master)
                   for k, u in SIGNALS.items()]
        mdf.append(signals, acq_name=ctl, comment=f"controller {ctl}; scenario {scenario}; map hash {map_hash}",
                   common_timebase=True)
    buf = io.BytesIO()
    mdf.save(buf, overwrite=True, add_history_block=False)
    mdf.close()
    return buf.getvalue()
