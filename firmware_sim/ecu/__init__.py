"""The ECU loop: its interface, the Python float64 spec, the C99 sources (``c/``), the ctypes binding, the gcc and cross builds and the emulated Cortex-M4F."""
