"""Layer 3, the studies: analyses and command-line studies on the core objects,
without FMUs: the plant's figures (``plant_study``), the linear closed-loop analysis
of every controller (``analysis``) and the tuning/validation studies of the
sliding-mode and baseline controllers (``smc_study``, ``baseline_study``).

May import the physics, the controllers and the co-simulation runtime; the
experiments may import the studies, never the other way round.  Never shipped
inside an FMU.
"""
