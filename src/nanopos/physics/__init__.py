"""Layer 0, the physics: the piezo axis (linear dynamics, Bouc-Wen hysteresis, the
whole plant) and the scan references, with the parameter helpers they share.

Imports numpy and scipy only, and nothing else of ``nanopos``: it knows nothing
about control, FMI, scenarios or files.  Every module here is shipped inside the
FMUs that need it, so intra-package imports are relative and this file imports
nothing.
"""
