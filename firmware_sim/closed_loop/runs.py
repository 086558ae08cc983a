"""Running controllers on a scenario with a map: the closed loops ``calib simulate`` and ``calib report`` show.

``run_controllers(dataset, scenario, controllers)`` builds each
controller's ECU loop (the Python spec, the C loop of a built library, the
loop cross-built for an emulated Cortex-M4F, or the implicit-MPC peer),
runs the scenario against the scenario's plant with the given sensors, and
returns the time series and the event metrics. The CLI only adds a
progress bar.
"""

from __future__ import annotations

__all__ = ["run_controllers", "run_loops", "ecu_loop", "CONTROLLERS", "C_CONTROLLERS", "FEEDFORWARDS",
           "OPTIMAL_SUFFIX"]

#: Every controller a run can have: the five of the ECU loop and the implicit-MPC peer.
CONTROLLERS = ("none", "ff", "lqr", "empc", "empc_lash", "impc")
#: The ones the C loop runs (impc is a Python benchmark: an online QP).
C_CONTROLLERS = ("none", "ff", "lqr", "empc", "empc_lash")
#: ``calib simulate --feedforward`` (pinned): the rate limiter (Eq. 21), the optimal feedforward's
#: compact law (docs/optimal_feedforward.md), or both side by side.
FEEDFORWARDS = ("rate_limiter", "optimal", "both")
#: A run with the optimal feedforward is named ``<controller><OPTIMAL_SUFFIX>`` (``empc_optimal``):
#: in metrics.json, the CSV file names and the figures' legends.
OPTIMAL_SUFFIX = "_optimal"


def ecu_loop(config, dataset, controller, library=None, allow_unverified=False):
    """The ECU loop of ``controller``: the C loop when a library is given, else
    the Python spec loop; ``impc`` is always the Python implicit MPC.
    ``allow_unverified`` lets ``aj_init`` accept a map that failed verification."""
    if controller == "impc":
        from firmware_sim.peers.impc import ImplicitMpcLoop

        c = config.controller
        return ImplicitMpcLoop(dataset.tables(controller), controller, c.Np, c.Nc, c.Q, c.R)
    if library is not None:
        from firmware_sim.ecu.c_binding import CLibrary, CLoop

        if isinstance(library, CLibrary):
            return CLoop(library, controller, allow_unverified=allow_unverified)
        from firmware_sim.ecu.arm_emulator import ArmLoop

        from firmware_sim.ecu.c_binding import INIT_ALLOW_UNVERIFIED

        return ArmLoop(library, controller, init_options=INIT_ALLOW_UNVERIFIED if allow_unverified else 0)
    from firmware_sim.ecu.spec_loop import SpecLoop

    return SpecLoop(dataset.tables(controller), controller)


def run_controllers(dataset, scenario, controllers, library=None, allow_unverified=False, sensors=None,
                    progress=None):
    """Run ``scenario`` in closed loop with each controller on the map ``dataset``.

    Parameters
    ----------
    dataset : MapDataset
    scenario : Scenario
    controllers : sequence of str
        ``none``, ``ff``, ``lqr``, ``empc``, ``empc_lash``, ``impc``.
    library : CLibrary or ArmTarget, optional
        Run the C loop of this library (or of this emulated target build)
        instead of the Python spec loop.
    allow_unverified : bool
        The C loop's ``aj_init`` gets ``AJ_INIT_ALLOW_UNVERIFIED`` (``--allow-unstable``).
    sensors : calib.sensor_config.Sensors, optional
        What the ECU reads (default: the map config's ``sensors``).
    progress : callable, optional
        ``progress(controller)`` gives the progress callback of that run.

    Returns
    -------
    results : dict
        Controller -> SimResult.
    metrics : dict
        ``{controller: {event: {metric: value}}}``.
    """
    makers = [(ctl, lambda ctl=ctl: ecu_loop(dataset.config, dataset, ctl, library, allow_unverified))
              for ctl in controllers]  # each built when its run starts
    return _run_each(dataset, scenario, makers, sensors, progress)


def run_loops(dataset, scenario, loops: dict, sensors=None, progress=None):
    """Run ``scenario`` in closed loop with each ECU loop of ``loops`` (name -> loop) on the map
    ``dataset``'s vehicle, as :func:`run_controllers` runs its controllers: the scenario's plant, the
    given sensors (default: the config's). Returns ``(results, metrics)`` keyed by those names."""
    return _run_each(dataset, scenario, [(name, lambda loop=loop: loop) for name, loop in loops.items()], sensors,
                     progress)


def _run_each(dataset, scenario, makers, sensors, progress):
    """``(results, metrics)`` of ``makers``: ``(name, callable building the loop)`` pairs."""
    from calib.design import design_point
    from firmware_sim.closed_loop.metrics import event_metrics
    from firmware_sim.closed_loop.simulate import scenario_plant, simulate

    config = dataset.config
    sensors = config.sensors if sensors is None else sensors
    hz = float(design_point(config).shuffle_hz)
    results, metrics = {}, {}
    for name, make in makers:
        res = simulate(scenario, make(), scenario_plant(config, scenario),
                       progress=None if progress is None else progress(name), sensors=sensors)
        results[name] = res
        metrics[name] = event_metrics(res, scenario, hz)
    return results, metrics
