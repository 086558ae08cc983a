"""The vehicle the ECU drives: the hybrid drivetrain plant with backlash, its solve_ivp oracle, the scenarios, the sensor model and batches of vehicles."""
