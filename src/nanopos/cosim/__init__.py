"""Layer 2, the co-simulation runtime: the pythonfmu slave base that every FMU script
derives from (``slave``, split by concern into ``fmi_states``, ``fmi_errors``,
``fmu_state`` and ``pythonfmu_fixes``), the FMUs' declarations (``declarations``, read by
both FMU kinds and the native code generator, no pythonfmu), the FMI host over fmpy and
ctypes (``fmi_host``), the fixed-step master (``master``), the same loop on the core
objects without FMI (``loop``), the model-name -> core-class registry (``registry``) and
the SSP package writer (``ssp``).

May import fmpy, pythonfmu, ctypes, numpy and the layers below
(:mod:`nanopos.declare`, :mod:`nanopos.physics`, :mod:`nanopos.control`); never the
experiments or the studies.  This file imports nothing, so that an FMU that ships
``slave`` does not pull in the master.
"""
