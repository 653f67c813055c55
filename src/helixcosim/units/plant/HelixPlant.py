"""HelixPlant FMU: thin pythonfmu wrapper around the :mod:`helixplant` physics package.

Every variable is declared once in ``VARIABLES``; ``step`` unpacks the inputs,
advances the physics once, and packs the outputs.
"""
from __future__ import annotations

import math

import numpy as np
from pythonfmu import DefaultExperiment
from pythonfmu.enums import Fmi2Status

try:  # inside the FMU: the copies it bundles, under its own names
    import helixplant_fmuglue as glue
    import helixplant as physics
except ModuleNotFoundError as _exc:  # in process (helixcosim's InProcessUnit): the installed package
    if _exc.name not in ("helixplant_fmuglue", "helixplant"):
        raise  # a bundled module failed to import (numpy missing, the kernels' library, ...): say why
    from helixcosim.units import glue
    from helixcosim.units.plant import helixplant as physics

K = physics.kernels
tangents = glue.tangents
N_TAN, TANGENT_SEEDS = tangents.N_TAN, physics.TANGENT_SEEDS
(STATE_NAMES, HelixGeometry, MagnetState, PlantIntegrator, PlantModel, PlantParams) = (
    physics.STATE_NAMES, physics.HelixGeometry, physics.MagnetState, physics.PlantIntegrator,
    physics.PlantModel, physics.PlantParams)

Var = glue.Var
STATE_UNITS = {"x": "m", "y": "m", "z": "m", "alpha": "rad", "beta": "rad", "gamma": "rad"}
MAGNET = (("magnet_x", "m", "actuator magnet position x (or offset from the robot CoM in position_mode 1)", 0.0),
          ("magnet_y", "m", "actuator magnet position y (or offset)", 0.0),
          ("magnet_z", "m", "actuator magnet position z (or offset)", 0.075),
          ("magnet_vx", "m/s", "actuator magnet velocity x", 0.0),
          ("magnet_vy", "m/s", "actuator magnet velocity y", 0.0),
          ("magnet_vz", "m/s", "actuator magnet velocity z", 0.0),
          ("magnet_mx", "A.m2", "actuator dipole moment x, lab frame", 0.0),
          ("magnet_my", "A.m2", "actuator dipole moment y, lab frame", 18.89),
          ("magnet_mz", "A.m2", "actuator dipole moment z, lab frame", 0.0),
          ("magnet_wx", "rad/s", "actuator magnet spin angular velocity x, lab frame", -2 * math.pi * 5.0),
          ("magnet_wy", "rad/s", "actuator magnet spin angular velocity y, lab frame", 0.0),
          ("magnet_wz", "rad/s", "actuator magnet spin angular velocity z, lab frame", 0.0))
MAGNET_NAMES = tuple(m[0] for m in MAGNET)

GEOMETRY = (("length", "m", "helix axial length L", 11.7e-3),
            ("pitch", "m", "helix pitch lambda", 3.0e-3),
            ("helix_radius", "m", "helix centre-line radius R (d_r/2)", 0.6e-3),
            ("filament_radius", "m", "filament radius a (d_t/2)", 0.06e-3),
            ("head_radius", "m", "radius of the equal-volume sphere modelling the NdFeB disk head", 0.5715e-3),
            ("head_position", "m", "axial position of the head centre (helix spans 0..L on the body e1 axis; "
             "default L + head radius: the head leads when swimming along +e1)", 12.2715e-3),
            ("rho_head", "kg/m3", "head density (NdFeB)", 7500.0),
            ("rho_tail", "kg/m3", "helix material density (photopolymer resin)", 1200.0))
REALS = (("eta1", "Pa.s", "viscosity of medium 1", 5.0),
         ("eta2", "Pa.s", "viscosity of medium 2 (Newtonian model)", 10.0),
         ("rho1", "kg/m3", "density of medium 1", 971.0),
         ("rho2", "kg/m3", "density of medium 2", 971.0),
         ("eta_gel", "Pa.s", "gel viscosity (medium2_model = 1), resisting every motion (4.39 Pa.s measured at 2 Hz)", 4.39),
         ("E_gel", "Pa", "gel elastic modulus (medium2_model = 1): Kelvin-Voigt resistance "
                         "sqrt(eta_gel^2 + (E_gel/(3 w))^2) of the motion other than the spin, w the robot's "
                         "spin rate; calibrated on the 2 Hz oil->gel slow-down (the paper measured 688 Pa)",
          physics.model.E_GEL_CALIBRATED),
         ("interface_x", "m", "a point of the interface plane, x", 0.048),
         ("interface_y", "m", "a point of the interface plane, y", 0.0),
         ("interface_z", "m", "a point of the interface plane, z", 0.0),
         ("interface_nx", "1", "interface normal x (towards medium 2)", 1.0),
         ("interface_ny", "1", "interface normal y", 0.0),
         ("interface_nz", "1", "interface normal z", 0.0),
         ("interface_width", "m", "width of the smooth medium indicator (0 = sharp)", 1e-4),
         ("m_head", "A.m2", "magnitude of the head's dipole moment", 6.23e-4),
         ("g", "m/s2", "gravitational acceleration (along -z)", 9.81),
         ("max_step", "s", "largest internal RK4 substep: every step starts with ceil(h / max_step) "
                           "equal substeps, refined while the error estimate exceeds the tolerances", 5e-3),
         ("rtol", "1", "relative tolerance of the RK4 substeps' local error estimate (embedded third-order "
                       "companion): |e_i| <= atol_i + rtol max(|x_i|, |x_i new|) for every substep",
          physics.model.RTOL),
         ("atol", "m", "absolute tolerance of the local error estimate of the position x, y, z",
          physics.model.ATOL),
         ("atol_angle", "rad", "absolute tolerance of the local error estimate of the Euler angles "
                               "alpha, beta, gamma", physics.model.ATOL_ANGLE),
         ("magnet_radius", "m", "radius of the actuator magnet's disk body, centred at the magnet position, "
                                "its axis along the magnet's spin axis (the bounding sphere when it does not "
                                "spin); the run ends when the robot touches it; 0 with magnet_height 0: a point",
          0.0175),
         ("magnet_height", "m", "height of the actuator magnet's disk body along its spin axis", 0.02),
         ("max_reynolds", "1", "largest admissible Reynolds number |U| (L + 2 head_radius) rho / eta of the "
                               "robot (Stokes flow); above it the results are marked invalid", 0.1))
INITIAL = tuple((f"{n}0", STATE_UNITS[n], f"initial {n}", 0.0) for n in STATE_NAMES)
INTS = (("handedness", "helix handedness: +1 right, -1 left", 1),
        ("n_segments", "number of arc-length segments of the tail", 96),
        ("drag_model", "local drag coefficients: 0 Lighthill, 1 Gray-Hancock", 0),
        ("medium2_model", "medium 2: 0 Newtonian (eta2), 1 viscoelastic gel", 0),
        ("position_mode", "magnet position input: 0 absolute, 1 offset from the robot CoM (ideal radial control)", 1),
        ("max_substeps", "most RK4 substeps in one communication step (ceil(h/max_step) at first, refined "
                         "from the error estimate); a step that needs more is refused with an error", 20000))
BOOLS = (("magnetic_force", "include the magnetic force (m.grad)B", True),
         ("gravity", "include gravity and buoyancy", True),
         ("buoyancy_torque_printed", "use Eq. 5 as printed instead of the physical buoyancy torque", False),
         ("internal_magnet", "ignore magnet inputs after initialisation and move the magnet uniformly "
                             "from its initial input state (standalone use)", False),
         ("zero_moment_no_magnet", "a magnet input with zero dipole moment means no magnet (no field, force or "
                                   "torque) instead of an error: for importers that pass zeros before their "
                                   "first exchange (fmpy's SSP simulator)", False))


def _parameters() -> list[Var]:
    vs = [Var(n, "parameter", u, d, s) for n, u, d, s in GEOMETRY + REALS + INITIAL]
    vs += [Var(n, "parameter", "1", d, s, type="Integer") for n, d, s in INTS]
    vs += [Var(n, "parameter", "1", d, s, type="Boolean") for n, d, s in BOOLS]
    return vs


def _outputs() -> list[Var]:
    # init_depends: what each output is in initialisation mode (ModelStructure/InitialUnknowns):
    # the state is its initial value, the tangents are zero (Eq. 15) and no right-hand side
    # has been evaluated; the other outputs are left undeclared (they depend on the parameters
    # and the magnet inputs)
    vs = [Var(n, "output", STATE_UNITS[n], f"state {n} (CoM position / ZYX Euler angle)", 0.0,
              init_depends=(f"{n}0",)) for n in STATE_NAMES]
    vs += [Var(n, "output", "m/s", f"lab-frame CoM velocity {n[-1]}", 0.0) for n in ("vx", "vy", "vz")]
    vs += [Var(n, "output", "rad/s", f"lab-frame angular velocity {n[-1]}", 0.0) for n in ("wx", "wy", "wz")]
    vs += [Var("spin_rate", "output", "rad/s", "robot rotation rate about its own axis", 0.0)]
    vs += [Var(n, "output", "1", f"helix axis direction (body e1) in the lab frame, {n[-1]}", 0.0)
           for n in ("axis_x", "axis_y", "axis_z")]
    vs += [Var(n, "output", "T", f"magnetic field at the robot's head, {n[-1]}", 0.0) for n in ("Bx", "By", "Bz")]
    vs += [Var(n, "output", "rad/s", f"angular velocity of the field vector at the robot, {n[-1]}", 0.0)
           for n in ("field_rate_x", "field_rate_y", "field_rate_z")]
    vs += [Var(n, "output", "N", f"magnetic force on the robot, {n[-1]}", 0.0) for n in ("Fm_x", "Fm_y", "Fm_z")]
    vs += [Var("tail_fraction", "output", "1", "fraction of the tail past the interface (in medium 2)", 0.0),
           Var("head_medium", "output", "1", "medium the head centre is in (1 or 2)", 1, type="Integer"),
           Var("n_rhs", "output", "1", "right-hand-side evaluations so far", 0, type="Integer",
               init_depends=())]
    # the outcome contract (units/OUTCOMES.md) and the integration's diagnostics
    vs += [Var("valid", "output", "1", "true while the results are inside the model's assumptions (Stokes "
               "flow, a moving state); false (latched) from the first step that left them", True,
               type="Boolean", init_depends=()),
           Var("terminated", "output", "1", "true once the run has ended (the robot reached the magnet's "
               "body); later steps hold the state and the outputs", False, type="Boolean", init_depends=()),
           Var("outcome", "output", "1", "0 while nothing happened, else the first event: 1 reached_magnet, "
               "2 reynolds, 3 stalled", 0, type="Integer", init_depends=()),
           Var("outcome_time", "output", "s", "simulated time of the first event (0 while outcome is 0)", 0.0,
               init_depends=()),
           Var("reynolds", "output", "1", "the robot's Reynolds number |U| (L + 2 head_radius) rho / eta at "
               "the step end, rho and eta of the medium the head is in", 0.0),
           Var("substeps", "output", "1", "RK4 substeps of the last step (its accepted attempt)", 0,
               type="Integer", init_depends=()),
           Var("error_estimate", "output", "1", "largest scaled local error estimate of the last step's "
               "substeps (<= 1: within rtol, atol, atol_angle)", 0.0, init_depends=())]
    return vs


def _tangent_seeds() -> list[Var]:
    # tangent directions (units/TANGENTS.md): the plant's sensitivities (Eqs. 13-18), each
    # direction seeded by one of its own parameters (tan{k}_param) or by the input tangents
    return [Var(tangents.seed_name(k), "parameter", "",
                f"name of the HelixPlant's own Real parameter that the study parameter λ_{k} is "
                f"(one of {', '.join(TANGENT_SEEDS)}), or empty when λ_{k} belongs to another unit "
                f"and reaches the plant only through the input tangents tan{k}_magnet_*", "",
                type="String") for k in range(N_TAN)]


def _tangent_inputs() -> list[Var]:
    return [Var(tangents.tangent_name(k, n), "input", "",
                f"d({n})/dλ_{k}, tangent of the input (held over the step like the value and moved "
                f"with the magnet within it), in {u} per unit of the parameter named by tan{k}_param",
                0.0) for k in range(N_TAN) for n, u, _, _ in MAGNET]


def _tangent_outputs() -> list[Var]:
    return [Var(tangents.tangent_name(k, s), "output", "",
                f"d({s})/dλ_{k}, the state tangent (the exact derivative of the RK4 map), in "
                f"{STATE_UNITS[s]} per unit of the parameter named by tan{k}_param", 0.0,
                init_depends=()) for k in range(N_TAN) for s in STATE_NAMES]


def _variables() -> tuple[Var, ...]:
    """The table, block by block from each block's first value reference (the next: 170)."""
    inputs = (Var(n, "input", u, d, s) for n, u, d, s in MAGNET)
    return (glue.numbered(0, _parameters()) + glue.numbered(47, inputs) + glue.numbered(59, _outputs())
            + glue.numbered(94, _tangent_seeds()) + glue.numbered(98, _tangent_inputs())
            + glue.numbered(146, _tangent_outputs()))


class HelixPlant(glue.TableSlave):
    """Helical microrobot in two media driven by a rotating permanent magnet (6-DOF RFT)."""

    VARIABLES = _variables()
    description = ("6-DOF resistive-force-theory model of a magnetic helical microrobot swimming "
                   "across a fluid/fluid or fluid/gel interface, with its forward sensitivity ODE")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.01)
    STATE_ATTRIBUTES = ("_x", "_T", "_mag", "_tmag", "_n_rhs", "_event")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._x = None
        self._mag = None
        self._T = None
        self._tmag = None  # the internal magnet's tangent columns (internal_magnet only)
        self._n_rhs = 0
        self._integ = None
        #: the outcome (units/OUTCOMES.md): (valid, terminated, outcome, outcome_time)
        self._event = (True, False, 0, 0.0)

    # ------------------------------------------------------------ parameters
    def plant_params(self) -> PlantParams:
        v = self.v
        geom = HelixGeometry(**{n: v[n] for n, *_ in GEOMETRY}, handedness=v["handedness"])
        return PlantParams(
            geometry=geom, n_segments=v["n_segments"],
            drag_model={0: "lighthill", 1: "gray_hancock"}.get(v["drag_model"], f"<{v['drag_model']}>"),
            medium2_model={0: "newtonian", 1: "gel"}.get(v["medium2_model"], f"<{v['medium2_model']}>"),
            interface_point=(v["interface_x"], v["interface_y"], v["interface_z"]),
            interface_normal=(v["interface_nx"], v["interface_ny"], v["interface_nz"]),
            position_mode=v["position_mode"],
            **{n: v[n] for n in ("eta1", "eta2", "rho1", "rho2", "eta_gel", "E_gel",
                                 "interface_width", "m_head", "g", "max_step", "magnetic_force",
                                 "rtol", "atol", "atol_angle", "magnet_radius", "magnet_height",
                                 "max_reynolds",
                                 "gravity", "buoyancy_torque_printed")})

    def check_parameters(self) -> list[str]:
        problems = []
        for name in ("drag_model", "medium2_model"):
            if self.v[name] not in (0, 1):
                problems.append(f"{name} = {self.v[name]!r} must be 0 or 1")
        if self.v["max_substeps"] < 1:
            problems.append(f"max_substeps = {self.v['max_substeps']!r} must be at least 1")
        try:
            problems += self.plant_params().problems()
        except (TypeError, ValueError) as exc:
            problems.append(str(exc))
        for n in (f"{s}0" for s in STATE_NAMES):
            if not math.isfinite(self.v[n]):
                problems.append(f"{n} = {self.v[n]!r} must be finite")
        problems += tangents.seed_problems([self.v[n] for n in tangents.SEED_NAMES], "HelixPlant",
                                           TANGENT_SEEDS, _REAL_PARAMETERS)
        if not problems and abs(math.cos(self.v["beta0"])) < 1e-6:
            problems.append(f"beta0 = {self.v['beta0']!r} is at the Euler-angle singularity")
        return problems

    def setup(self) -> None:
        self._event = (True, False, 0, 0.0)
        model = PlantModel(self.plant_params())
        self._integ = PlantIntegrator(model, [self.v[f"{s}0"] for s in STATE_NAMES],
                                      [self.v[n] for n in tangents.SEED_NAMES])
        self._x, self._T = self._integ.x, self._integ.T
        if self.v["internal_magnet"]:
            self._mag = self._read_magnet()  # the plant moves this magnet itself: it must be valid
            self._tmag = self._read_tangents(self._mag)  # and its input tangents with it
            self._publish(self._mag)
            return
        self._mag = self._tmag = None
        try:
            mag = self._read_magnet()
        except glue.FmuInputError:
            # Importers that pass values between units during initialisation (libcosim) may give
            # the magnet inputs before the actuator has computed them: they are checked when the
            # first step reads them, and until then only the state outputs are published.
            self._publish_state()
            return
        try:
            self._publish(mag)
        except ValueError:  # e.g. the magnet still at the robot: the first step decides
            self._publish_state()

    # ---------------------------------------------------------------- step
    def _read_magnet(self) -> MagnetState:
        self.check_finite(MAGNET_NAMES)
        v = self.v
        u = np.array(self.values(MAGNET_NAMES), dtype=float)  # position, velocity, moment, spin
        mag = MagnetState(u[0:3], u[3:6], u[6:9], u[9:12])
        if float(mag.moment @ mag.moment) == 0.0:
            if not v["zero_moment_no_magnet"]:
                raise glue.FmuInputError("actuator dipole moment (magnet_mx, magnet_my, magnet_mz) = "
                                         f"{mag.moment.tolist()} is zero (an unconnected magnet? set "
                                         "zero_moment_no_magnet = true if that means no magnet)")
            # no magnet: field, force and torque are exactly zero (they scale with the moment) and
            # the position is irrelevant; it is put 1 km away because the kernels refuse a magnet
            # at the robot (the inputs of an importer's first step may all be zero)
            far = np.array([1e3, 0.0, 0.0])
            if not v["position_mode"]:
                far = far + self._x[:3]
            zero = np.zeros(3)
            mag = MagnetState(far, zero, zero, mag.spin)
        return mag

    def _read_tangents(self, mag: MagnetState) -> MagnetState | None:
        """The directions' input tangents as magnet-derivative columns (None when all are zero,
        or when a zero moment means no magnet: then the plant does not see the inputs)."""
        values = self.values(_TAN_INPUT_NAMES)
        if not any(values):  # all zero (the usual open-loop case; a NaN is truthy: checked below)
            return None
        self.check_finite(_TAN_INPUT_NAMES)
        if float(mag.moment @ mag.moment) == 0.0:
            return None
        return physics.tangent_magnet(mag, np.array(values, dtype=float).reshape(N_TAN, 12))

    def _opts(self, h: float) -> K.StepOpts:
        """The error-controlled step's options; refuses a max_step that needs more than
        max_substeps substeps for this h before anything is integrated."""
        max_step, cap = self.v["max_step"], self.v["max_substeps"]
        n = max(1, math.ceil(h / max_step - 1e-9))
        if n > cap:
            raise glue.FmuInputError(f"max_step = {max_step!r} s needs {n} RK4 substeps for the "
                                     f"communication step h = {h!r} s (max_substeps = {cap})")
        return self._integ.model.step_opts(cap)

    def step(self, t: float, h: float) -> None:
        if self._event[1]:  # terminated: hold the state and the outputs (units/OUTCOMES.md)
            self.v["substeps"], self.v["error_estimate"] = 0, 0.0
            return
        if self._mag is not None:
            mag, tan = self._mag, self._tmag
        else:
            mag = self._read_magnet()
            tan = self._read_tangents(mag)
        opts = self._opts(h)
        integ = self._integ
        integ.x, integ.T, integ.n_rhs = self._x, self._T, self._n_rhs
        x_before = self._x
        try:
            info = integ.step(h, mag if tan is None else tan, opts=opts)
        except physics.ToleranceError as exc:
            raise glue.FmuInputError(f"at t = {t + exc.info.advanced!r} s (step from t = {t!r} s): "
                                     f"{exc}") from None
        except (ValueError, ArithmeticError) as exc:  # the magnet at the point head, the Euler singularity
            raise glue.FmuInputError(f"step from t = {t!r} s: {exc}") from None
        # the internal magnet carries its derivatives on; for the outputs the state suffices
        end = mag.advanced(info.advanced, derivatives=False)
        if self._mag is not None:
            self._mag = mag.advanced(h)
            self._tmag = tan.advanced(h) if tan is not None else None
        self._x, self._T, self._n_rhs = integ.x, integ.T, integ.n_rhs
        out = self._publish(end)
        self.v["substeps"], self.v["error_estimate"] = int(info.substeps), float(info.err)
        self._admissibility(t, h, info, out, x_before, mag)

    def _admissibility(self, t: float, h: float, info, out: dict, x_before, mag: MagnetState) -> None:
        """The outcome events of this step (units/OUTCOMES.md): the contact with the magnet's
        body (ends the run), the Reynolds number above max_reynolds and a stalled state (mark
        the results invalid); each logs one warning."""
        valid, terminated, outcome, when = self._event
        model, v = self._integ.model, self.v
        re = model.reynolds(out["U"], out["head_sigma"])
        v["reynolds"] = re
        events = []
        if info.contact:
            terminated = True
            tc = t + info.advanced
            part = "its head" if info.contact == 1 else "a point of its tail"
            events.append((1, tc, f"the robot reached the magnet at t = {tc:.6g} s: head "
                                  f"{info.distance:.4g} m from the magnet's centre ({part} touched the "
                                  f"{v['magnet_radius']!r} m x {v['magnet_height']!r} m disk); the run ends "
                                  "here and the state is held"))
        if valid and not info.contact and not re <= v["max_reynolds"]:  # at a contact the contact is the event
            valid = False
            speed = float(np.linalg.norm(out["U"]))
            events.append((2, t + info.advanced,
                           f"the robot left the Stokes regime at t = {t + info.advanced:.6g} s: Reynolds number "
                           f"{re:.4g} > max_reynolds = {v['max_reynolds']!r} (speed {speed:.4g} m/s, length "
                           f"{model.robot_length:.4g} m); the results from here are not valid"))
        if valid and not info.contact and K.stalled(x_before, self._x, mag.moment):  # a contact holds it
            valid = False
            events.append((3, t + h, f"the robot's state stalled at t = {t + h:.6g} s: all six states are "
                                     f"unchanged over the step from t = {t!r} s while the magnet acts "
                                     "(moment non-zero); the results from here are not valid"))
        for code, tc, message in events:
            if outcome == 0:
                outcome, when = code, tc
            self.log(f"{self.instance_name}: {message}", Fmi2Status.warning)
        self._event = (valid, terminated, outcome, when)
        v["valid"], v["terminated"], v["outcome"], v["outcome_time"] = self._event

    def _publish_state(self) -> None:
        self.v.update(zip(STATE_NAMES, self._x.tolist()))
        self.v.update(zip(_TAN_OUTPUT_NAMES, self._T.T.ravel().tolist()))

    def _publish(self, mag: MagnetState) -> dict:
        out = self._integ.outputs(mag)
        v = self.v
        vec = np.concatenate([self._x, out["U"], out["omega"], out["axis"], out["B"],
                              out["field_rate"], out["F_m"]])
        v.update(zip(_VECTOR_OUTPUTS, vec.tolist()))
        v["spin_rate"] = out["spin_rate"]
        v["tail_fraction"] = out["tail_fraction"]
        v["head_medium"] = 2 if out["head_sigma"] > 0.5 else 1
        v["n_rhs"] = int(self._n_rhs)
        v.update(zip(_TAN_OUTPUT_NAMES, self._T.T.ravel().tolist()))
        return out


#: output names in the order _publish packs them
_VECTOR_OUTPUTS = (STATE_NAMES + ("vx", "vy", "vz", "wx", "wy", "wz", "axis_x", "axis_y", "axis_z",
                                  "Bx", "By", "Bz", "field_rate_x", "field_rate_y", "field_rate_z",
                                  "Fm_x", "Fm_y", "Fm_z"))
#: the directions' input tangents, k-major in MAGNET order, and their state tangents, k-major
_TAN_INPUT_NAMES = tangents.tangent_names(MAGNET_NAMES)
_TAN_OUTPUT_NAMES = tangents.tangent_names(STATE_NAMES)
#: the Real parameters (for the message refusing one as a tangent direction)
_REAL_PARAMETERS = {n: "Real" for n, *_ in GEOMETRY + REALS + INITIAL}
