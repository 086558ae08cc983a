"""Identification of the drivetrain from measured traces (``calib identify``).

* :mod:`firmware_sim.identification.fit`: the grey-box fit of the hybrid
  plant (:mod:`firmware_sim.vehicle.plant`) to the event windows;
* :mod:`firmware_sim.identification.files`: what ``calib identify`` writes
  (the config overlay, ``identify.json``, the fit figures).

The traces and their event windows are read by :mod:`calib.identify`.
"""
