"""Pass-through stand-in for ScanReference.fmu (benchmark FMI floor): same ports, no maths."""

from nanopos.cosim.slave import NanoposSlave, StatelessCore


class FloorReference(NanoposSlave):
    description = "FMI-floor stand-in: outputs y_ref, dy_ref held at 0."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("y_ref", "output", 0.0, "reference position (constant)", "um")
        self.port("dy_ref", "output", 0.0, "reference velocity (constant)", "um/s")

    def build_core(self):
        self.core = StatelessCore()

    def step_core(self, t, h):
        pass
