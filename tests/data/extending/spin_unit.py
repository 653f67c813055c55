"""A Python unit: commands the actuator's field frequency f_cmd [Hz], ramping from f0 to f1 over ramp [s]."""
from helixcosim.cosim.contract import PythonUnit, VarInfo


class SpinRamp(PythonUnit):
    """Used in a scenario as ``fmu = "python:spin_unit:SpinRamp"`` (its folder on sys.path)."""

    model = "SpinRamp"
    VARIABLES = (  # name, value reference, type, causality, variability, description [SI unit], start
        VarInfo("f0", 0, "Real", "parameter", "fixed", "start frequency [Hz]", 2.0),
        VarInfo("f1", 1, "Real", "parameter", "fixed", "end frequency [Hz]", 4.0),
        VarInfo("ramp", 2, "Real", "parameter", "fixed", "ramp duration [s]", 1.0),
        VarInfo("f_cmd", 3, "Real", "output", "discrete", "commanded frequency [Hz]", 2.0),
    )

    def initialize(self, start_values, t0, stop=None):
        super().initialize(start_values, t0, stop)
        if not self.values["ramp"] > 0:
            raise ValueError(f"{self.name}: ramp = {self.values['ramp']!r} s must be positive")
        self.values["f_cmd"] = self.values["f0"]

    def do_step(self, t, h):  # the output at the end of the step [t, t + h]
        v = self.values
        v["f_cmd"] = v["f0"] + (v["f1"] - v["f0"]) * min(1.0, (t + h) / v["ramp"])
