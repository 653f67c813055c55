"""Tracker FMU: two orthogonal 60 fps cameras (x–y and y–z views) with fusion.

Thin pythonfmu slave over :class:`camtracker.StereoTracker`; the variable table
comes from :mod:`camtracker` (one source of truth).  See ``README.md`` for the
models and every variable.
"""
from __future__ import annotations

import numpy as np
import pythonfmu

try:  # inside the FMU: the copies it bundles, under its own names
    import camtracker_fmuglue as glue
    import camtracker
except ImportError:  # in process (helixcosim's InProcessUnit): the installed package
    from helixcosim import fmuglue as glue
    from helixcosim import camtracker

_INPUT_NAMES = tuple(s.name for s in camtracker.INPUTS)
_PARAM_NAMES = tuple(s.name for s in camtracker.PARAMETERS + camtracker.TANGENT_PARAMETERS)
_TANGENT_INPUT_NAMES = tuple(s.name for s in camtracker.TANGENT_INPUTS)  # k-major, as x..gamma


def _variables() -> tuple[glue.Var, ...]:
    table = []
    for s in camtracker.PARAMETERS + camtracker.TANGENT_PARAMETERS:
        table.append(glue.Var(s.name, "parameter", s.unit, s.description, s.default, s.type))
    for s in camtracker.INPUTS + camtracker.TANGENT_INPUTS:
        table.append(glue.Var(s.name, "input", s.unit, s.description, s.default, s.type))
    # sample-and-hold outputs: piecewise constant, changed only in do_step (no feedthrough);
    # their tangents likewise (captured, held and shown with the values)
    for s in camtracker.OUTPUTS + camtracker.TANGENT_OUTPUTS:
        table.append(glue.Var(s.name, "output", s.unit, s.description, s.default, s.type,
                              variability="discrete", depends=()))
    for s in camtracker.LOCALS:
        table.append(glue.Var(s.name, "local", s.unit, s.description, s.default, s.type,
                              variability="discrete"))
    return tuple(table)


class Tracker(glue.TableSlave):
    """Two-camera tracker of the helical robot's position and axis."""

    description = ("Two orthogonal cameras (x-y and y-z views, 60 fps, 0.2 mm noise, pixel "
                   "quantisation, latency, dropped frames, outliers) and their fusion into a 3D "
                   "position and helix-axis estimate")
    default_experiment = pythonfmu.DefaultExperiment(start_time=0.0, stop_time=10.0,
                                                     step_size=1.0 / 60.0)
    VARIABLES = _variables()
    STATE_ATTRIBUTES = ("model",)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.model: camtracker.StereoTracker | None = None

    def check_parameters(self) -> list[str]:
        return camtracker.check_parameters({n: self.v[n] for n in _PARAM_NAMES})

    def setup(self) -> None:
        self.model = camtracker.StereoTracker.from_parameters(
            {n: self.v[n] for n in _PARAM_NAMES})
        self.v.update(self.model.outputs())
        self.v.update(self.model.tangent_outputs())

    def step(self, t: float, h: float) -> None:
        self.check_finite(_INPUT_NAMES + _TANGENT_INPUT_NAMES)
        x, y, z, alpha, beta, gamma = self.values(_INPUT_NAMES)
        tan = np.array(self.values(_TANGENT_INPUT_NAMES), dtype=float).reshape(
            camtracker.N_TAN, 6)
        try:
            self.model.advance(t, h, (x, y, z), (alpha, beta, gamma), tan[:, :3], tan[:, 3:])
        except ValueError as exc:  # a refused input or step (the message names it)
            raise glue.FmuInputError(str(exc)) from None
        self.v.update(self.model.outputs())
        if self.model.tangents_active:  # else every tangent output is still the 0 of setup()
            self.v.update(self.model.tangent_outputs())
