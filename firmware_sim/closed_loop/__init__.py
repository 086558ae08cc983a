"""The closed loop: an ECU loop driving the vehicle through the sensor model, scenario by scenario, and the metrics of a run."""
