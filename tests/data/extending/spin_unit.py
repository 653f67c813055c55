"""A Python unit: commands the actuator's field frequency f_cmd [Hz], ramping from f0 to f1 over ramp [s]."""
from helixcosim.cosim.contract import VarInfo


class SpinRamp:
    """Used in a scenario as ``fmu = "python:spin_unit:SpinRamp"`` (its folder on sys.path)."""

    model = "SpinRamp"

    def __init__(self, name):
        self.name, self.messages = name, []          # messages: (status, text), 1 = warning
        self.variables = {                           # value references 0, 1, ... in declaration order
            "f0": VarInfo("f0", 0, "Real", "parameter", "fixed", "start frequency [Hz]", 2.0),
            "f1": VarInfo("f1", 1, "Real", "parameter", "fixed", "end frequency [Hz]", 4.0),
            "ramp": VarInfo("ramp", 2, "Real", "parameter", "fixed", "ramp duration [s]", 1.0),
            "f_cmd": VarInfo("f_cmd", 3, "Real", "output", "discrete", "commanded frequency [Hz]", 2.0),
        }
        self.reset()

    def reset(self):
        self.values = {k: v.start for k, v in self.variables.items()}

    def outputs(self):
        return ["f_cmd"]

    def initialize(self, start_values, t0, stop=None):
        self.values.update(start_values)
        if not self.values["ramp"] > 0:
            raise ValueError(f"{self.name}: ramp = {self.values['ramp']!r} s must be positive")
        self.values["f_cmd"] = self.values["f0"]

    def setter(self, names):
        return lambda values, time=None: self.values.update(zip(names, values))

    def getter(self, names):
        return lambda time=None: [self.values[n] for n in names]

    def set(self, names, values, time=None):
        self.setter(names)(values)

    def get(self, names, time=None):
        return self.getter(names)()

    def do_step(self, t, h):  # the output at the end of the step [t, t + h]
        v = self.values
        v["f_cmd"] = v["f0"] + (v["f1"] - v["f0"]) * min(1.0, (t + h) / v["ramp"])

    def free(self):
        pass
