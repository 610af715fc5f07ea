"""Pass-through stand-in for PiezoAxis.fmu (benchmark FMI floor): outputs follow u."""

from nanopos.cosim.slave import NanoposSlave, StatelessCore


class FloorPlant(NanoposSlave):
    description = "FMI-floor stand-in: same ports as PiezoAxis, y_s = y = H = u."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("u", "input", 0.0, "input", "V")
        self.port("disturbance", "input", 0.0, "disturbance", "um")
        self.port("y_s", "output", 0.0, "= u", "V")
        self.port("y", "output", 0.0, "= u", "um")
        self.port("H", "output", 0.0, "= u", "um")
        self.port("saturated", "output", 0, "always 0", kind="integer")

    def build_core(self):
        self.core = StatelessCore()

    def step_core(self, t, h):
        self.y_s = self.y = self.H = self.u
