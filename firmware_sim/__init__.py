"""The ECU loop and the vehicle it drives, in sub-packages by concern (ARCHITECTURE.md):
``vehicle`` (plant, oracle, scenarios, sensors), ``ecu`` (the loop: spec, C, builds, target),
``peers`` (the implicit MPC), ``closed_loop`` (simulation and metrics), ``evaluation``
(checks and goals) and ``outputs`` (CSV, figures, MDF4)."""
