"""Pass-through stand-in for a controller FMU (benchmark FMI floor): u = y_s."""

from nanopos.cosim.slave import NanoposSlave, StatelessCore


class FloorController(NanoposSlave):
    description = "FMI-floor stand-in: same ports as the controllers, u = 0 * y_s."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("y_ref", "input", 0.0, "reference position", "um")
        self.port("dy_ref", "input", 0.0, "reference velocity", "um/s")
        self.port("y_s", "input", 0.0, "sensor voltage", "V")
        self.port("u", "output", 0.0, "command", "V")

    def build_core(self):
        self.core = StatelessCore()

    def step_core(self, t, h):
        self.u = 0.0 * self.y_s
