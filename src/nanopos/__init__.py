"""nanopos: piezo nanopositioner axis, its controllers and their co-simulation.

The package is layered; a module imports only from its own layer or the layers
below it, and no two modules import each other (``tests/test_layers.py``):

====  ===================  ==========================================================
-1    ``declare``          the declaration language of the FMUs (ports, parameters,
                           checks, constraints, presets); standard library only
0     ``physics``          the axis (linear part, Bouc-Wen, plant) and the references;
                           numpy/scipy only
1     ``control``          the controllers and the feedforward; numpy/scipy + physics
2     ``cosim``            the FMU runtime (pythonfmu slave base), the FMI host, the
                           master, the in-process loop, the registry, SSP packages
3     ``studies``          analyses and studies on the core objects
3     ``experiments``      scenarios, runner, results, report, plots, the CLI
====  ===================  ==========================================================

Physics and control know nothing about FMI.  The FMUs under ``fmus/`` are thin
shells that ship only the modules they import (``build_fmus.py``).
"""

__version__ = "0.1.0"
