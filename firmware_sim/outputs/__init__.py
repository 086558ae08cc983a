"""What a simulation writes: time-series CSV, metrics JSON, figures and MDF4."""
