"""Tracker FMU: two orthogonal 60 fps cameras (x–y and y–z views) with fusion.

Thin pythonfmu slave over :class:`camtracker.StereoTracker`; the variable table
is made of :mod:`camtracker`'s rows (one source of truth), its tangent variables from the glue's
tangent protocol, block by block from each block's first value reference.  See ``README.md`` for the
models and every variable.
"""
from __future__ import annotations

import numpy as np
import pythonfmu

try:  # inside the FMU: the copies it bundles, under its own names
    import camtracker_fmuglue as glue
    import camtracker
except ModuleNotFoundError as _exc:  # in process (helixcosim's InProcessUnit): the installed package
    if _exc.name not in ("camtracker_fmuglue", "camtracker"):
        raise  # a bundled module failed to import (numpy missing, the kernels' library, ...): say why
    from helixcosim.units import glue
    from helixcosim.units.tracker import camtracker

tangents = glue.tangents
N_TAN = tangents.N_TAN
_INPUT_NAMES = tuple(name for name, *_ in camtracker.INPUTS)
_PARAM_NAMES = tuple(name for name, *_ in camtracker.PARAMETERS)
_PARAM_TYPES = {name: typ for name, _, _, _, typ in camtracker.PARAMETERS}
_TANGENT_INPUT_NAMES = tangents.tangent_names(camtracker.TANGENT_INPUT_NAMES)  # k-major, as x..gamma
#: every input, checked finite at each step
_CHECKED_INPUTS = _INPUT_NAMES + _TANGENT_INPUT_NAMES
_UNITS = {name: unit for name, unit, *_ in camtracker.INPUTS + camtracker.OUTPUTS}
_QUANT_NOTE = ("0 with quantisation on (rounding to pixels has derivative 0; set the camera "
               "resolution to inf to turn it off) except along a fov or resolution, where the "
               "pixel centre moves")
#: what each tangent output is
_OUTPUT_WHAT = {
    "cam1_x": "camera 1 measured x, sampled and held like the value; " + _QUANT_NOTE,
    "cam1_y": "camera 1 measured y, sampled and held like the value; " + _QUANT_NOTE,
    "cam2_y": "camera 2 measured y, sampled and held like the value; " + _QUANT_NOTE,
    "cam2_z": "camera 2 measured z, sampled and held like the value; " + _QUANT_NOTE,
    "est_x": "fused x (= tan of cam1_x)",
    "est_y": "fused y, the inverse-variance weighted mean differentiated exactly (weights too)",
    "est_z": "fused z (= tan of cam2_z)",
    "axis_x": "helix axis, differentiated through the fusion and the normalisation",
    "axis_y": "helix axis, differentiated through the fusion and the normalisation",
    "axis_z": "helix axis, differentiated through the fusion and the normalisation",
}


def _tangent_description(name: str, k: int, what: str) -> str:
    return (f"d({name})/dλ_{k}, {what}, in {_UNITS[name]} per unit of the parameter named by "
            f"{tangents.seed_name(k)}")


def _seeds() -> list[glue.Var]:
    """The tangent directions' seeds (units/TANGENTS.md)."""
    return [glue.Var(tangents.seed_name(k), "parameter", "", "name of the Tracker's own "
                     f"Real parameter that the study parameter λ_{k} is (e.g. cam1_sigma), "
                     f"or empty when λ_{k} belongs to another unit and reaches the Tracker "
                     "only through its input tangents", "", "String") for k in range(N_TAN)]


def _tangent_inputs() -> list[glue.Var]:
    return [glue.Var(tangents.tangent_name(k, u), "input", "",
                     _tangent_description(u, k, "tangent of the input"), 0.0, "Real")
            for k in range(N_TAN) for u in camtracker.TANGENT_INPUT_NAMES]


def _tangent_outputs() -> list[glue.Var]:
    # captured, held and shown with the values (no feedthrough)
    return [glue.Var(tangents.tangent_name(k, y), "output", "",
                     _tangent_description(y, k, _OUTPUT_WHAT[y]), 0.0, "Real",
                     variability="discrete", depends=())
            for k in range(N_TAN) for y in camtracker.TANGENT_OUTPUT_NAMES]


def _variables() -> tuple[glue.Var, ...]:
    """The table, block by block from each block's first value reference (the next: 110)."""
    numbered, rows = glue.numbered, glue.from_rows
    # sample-and-hold outputs: piecewise constant, changed only in do_step (no feedthrough)
    return (numbered(0, rows("parameter", camtracker.PARAMETERS)) + numbered(19, _seeds())
            + numbered(23, rows("input", camtracker.INPUTS)) + numbered(29, _tangent_inputs())
            + numbered(53, rows("output", camtracker.OUTPUTS, variability="discrete", depends=()))
            + numbered(68, _tangent_outputs())
            + numbered(108, rows("local", camtracker.LOCALS, variability="discrete")))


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

    def _seeds(self) -> tuple[str, ...]:
        return tuple(self.v[n] for n in tangents.SEED_NAMES)

    def check_parameters(self) -> list[str]:
        return (camtracker.check_parameters({n: self.v[n] for n in _PARAM_NAMES})
                + tangents.seed_problems(self._seeds(), "Tracker", camtracker.TANGENT_SEEDS,
                                         _PARAM_TYPES))

    def _tangent_outputs(self) -> dict[str, float]:
        """The model's output tangents named as this slave's variables."""
        d = self.model.output_tangents()
        return {tangents.tangent_name(k, y): float(d[y][k]) for k in range(N_TAN)
                for y in camtracker.TANGENT_OUTPUT_NAMES}

    def setup(self) -> None:
        self.model = camtracker.StereoTracker.from_parameters(
            {n: self.v[n] for n in _PARAM_NAMES}, self._seeds())
        self.v.update(self.model.outputs())
        self.v.update(self._tangent_outputs())

    def step(self, t: float, h: float) -> None:
        self.check_finite(_CHECKED_INPUTS)
        x, y, z, alpha, beta, gamma = self.values(_INPUT_NAMES)
        values = self.values(_TANGENT_INPUT_NAMES)
        if self.model.tangents_active or any(values):
            tan = np.array(values, dtype=float).reshape(N_TAN, 6)
            dpos, dang = tan[:, :3], tan[:, 3:]
        else:  # all zero (and finite, checked above) while inactive: the model's default
            dpos = dang = None
        try:
            changed = self.model.advance(t, h, (x, y, z), (alpha, beta, gamma), dpos, dang)
        except ValueError as exc:  # a refused input or step (the message names it)
            raise glue.FmuInputError(str(exc)) from None
        if not changed:  # no frame became visible: the outputs hold (sample and hold)
            return
        self.v.update(self.model.outputs())
        if self.model.tangents_active:  # else every tangent output is still the 0 of setup()
            self.v.update(self._tangent_outputs())
