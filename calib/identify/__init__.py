"""What ``calib identify`` reads: logged traces and the usable events in them.

* :mod:`calib.identify.traces` reads the logged channels (MDF4, CSV);
* :mod:`calib.identify.events` finds the usable events and cuts them into fit windows.

The fit itself runs the simulation's plant, so it lives in
:mod:`firmware_sim.identification`.
"""
