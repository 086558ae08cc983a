"""Anti-jerk calibration: drivetrain model, closed-form eMPC, LQR, observer.

Pure numerics and configuration; never renders text or calls a compiler.
"""

__version__ = "0.1.0"
