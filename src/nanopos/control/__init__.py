"""Layer 1, the controllers of the nanopositioner axis: GFNTSMC and LHOSMC (with their
jets, observer and stable inversion), PPF-I, PID and the inverse Bouc-Wen feedforward.

May import numpy, scipy and :mod:`nanopos.physics`; knows nothing about FMI,
masters, scenarios or files.  Shipped inside the controller FMUs: imports are
relative and this file imports nothing.

Every controller is a plain object with the same sampled-data interface::

    ctrl.reset()
    u = ctrl.step(y_ref, dy_ref, y_s, h)   # samples at t_k -> command held over [t_k, t_k + h]
    st = ctrl.get_state()                  # JSON-serialisable, complete internal state
    ctrl.set_state(st)

Units: ``y_ref`` [um], ``dy_ref`` [um/s], ``y_s`` sensor volts [V], ``h`` [s],
``u`` amplifier input [V].  Higher derivatives of the reference are taken as
zero (exact between the corners of triangle and raster scans).
"""
