"""nanopos: piezo nanopositioner axis, its controllers and their co-simulation.

The physics and control laws here are plain numpy/scipy and know nothing about
FMI; the FMU wrappers under ``fmus/`` are thin shells around them.
"""

__version__ = "0.1.0"
