"""Layer 3, the experiments: scenario files and their schema (``scenario``), results
on disk (``results``), the report beside the paper (``report``), the figures
(``plots``) and the ``nanopos`` command (``cli``).

May import every layer below (physics, control, cosim) and the studies; nothing
imports it.  Never shipped inside an FMU.
"""
