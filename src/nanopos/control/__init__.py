"""Controllers of the nanopositioner axis (no FMI).

Every controller is a plain object with the same sampled-data interface::

    ctrl.reset()
    u = ctrl.step(y_ref, dy_ref, y_s, h)   # samples at t_k -> command held over [t_k, t_k + h]
    st = ctrl.get_state()                  # JSON-serialisable, complete internal state
    ctrl.set_state(st)

Units: ``y_ref`` [um], ``dy_ref`` [um/s], ``y_s`` sensor volts [V], ``h`` [s],
``u`` amplifier input [V].  Higher derivatives of the reference are taken as
zero (exact between the corners of triangle and raster scans).
"""
