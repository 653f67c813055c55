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
except ImportError:  # in process (helixcosim's InProcessUnit): the installed package
    from helixcosim import fmuglue as glue
    from helixcosim import helixplant as physics

K = physics.kernels
N_TAN, TANGENT_SEEDS = physics.N_TAN, physics.TANGENT_SEEDS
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

#: largest |lambda| dt the RK4 substeps may take, lambda an eigenvalue of the state Jacobian at the
#: step start: RK4 is unstable beyond 2.785 (real axis) / 2.83 (imaginary axis), and its result
#: is then numerical garbage (the robot thrown metres away); the substeps are refined to stay
#: below it, up to the parameter max_substeps per communication step (beyond, the step is refused
#: instead of running for minutes inside one fmi2DoStep that no host can interrupt)
RK4_LIMIT = 2.5
#: the |lambda| dt the substeps are refined to when ceil(h/max_step) substeps exceed RK4_LIMIT:
#: stability alone is not enough (at |lambda| dt = 2.5 RK4 damps a decaying mode by 0.65 per
#: substep instead of exp(-2.5) = 0.08, and the robot's attitude lags); at 1.0 it is 0.375 vs 0.368
RK4_REFINED = 1.0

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
         ("max_step", "s", "largest internal RK4 step", 5e-3))
INITIAL = tuple((f"{n}0", STATE_UNITS[n], f"initial {n}", 0.0) for n in STATE_NAMES)
INTS = (("handedness", "helix handedness: +1 right, -1 left", 1),
        ("n_segments", "number of arc-length segments of the tail", 96),
        ("drag_model", "local drag coefficients: 0 Lighthill, 1 Gray-Hancock", 0),
        ("medium2_model", "medium 2: 0 Newtonian (eta2), 1 viscoelastic gel", 0),
        ("position_mode", "magnet position input: 0 absolute, 1 offset from the robot CoM (ideal radial control)", 1),
        ("max_substeps", "most RK4 substeps in one communication step (ceil(h/max_step), refined to "
                         "|lambda| dt <= 1 when it exceeds 2.5: fast dynamics, low viscosities); beyond, the step is refused",
         20000))
BOOLS = (("magnetic_force", "include the magnetic force (m.grad)B", True),
         ("gravity", "include gravity and buoyancy", True),
         ("buoyancy_torque_printed", "use Eq. 5 as printed instead of the physical buoyancy torque", False),
         ("internal_magnet", "ignore magnet inputs after initialisation and move the magnet uniformly "
                             "from its initial input state (standalone use)", False),
         ("zero_moment_no_magnet", "a magnet input with zero dipole moment means no magnet (no field, force or "
                                   "torque) instead of an error: for importers that pass zeros before their "
                                   "first exchange (fmpy's SSP simulator)", False))


def _variables() -> tuple[Var, ...]:
    vs = [Var(n, "parameter", u, d, s) for n, u, d, s in GEOMETRY + REALS + INITIAL]
    vs += [Var(n, "parameter", "1", d, s, type="Integer") for n, d, s in INTS]
    vs += [Var(n, "parameter", "1", d, s, type="Boolean") for n, d, s in BOOLS]
    vs += [Var(n, "input", u, d, s) for n, u, d, s in MAGNET]
    # init_depends: what each output is in initialisation mode (ModelStructure/InitialUnknowns):
    # the state is its initial value, the tangents are zero (Eq. 15) and no right-hand side
    # has been evaluated; the other outputs are left undeclared (they depend on the parameters
    # and the magnet inputs)
    vs += [Var(n, "output", STATE_UNITS[n], f"state {n} (CoM position / ZYX Euler angle)", 0.0,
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
    # tangent directions (fmus/TANGENTS.md): the plant's sensitivities (Eqs. 13-18), each
    # direction seeded by one of its own parameters (tan{k}_param) or by the input tangents
    vs += [Var(f"tan{k}_param", "parameter", "",
               f"name of the HelixPlant's own Real parameter that the study parameter λ_{k} is "
               f"(one of {', '.join(TANGENT_SEEDS)}), or empty when λ_{k} belongs to another unit "
               f"and reaches the plant only through the input tangents tan{k}_magnet_*", "",
               type="String") for k in range(N_TAN)]
    vs += [Var(f"tan{k}_{n}", "input", "",
               f"d({n})/dλ_{k}, tangent of the input (held over the step like the value and moved "
               f"with the magnet within it), in {u} per unit of the parameter named by tan{k}_param",
               0.0) for k in range(N_TAN) for n, u, _, _ in MAGNET]
    vs += [Var(f"tan{k}_{s}", "output", "",
               f"d({s})/dλ_{k}, the state tangent (the exact derivative of the RK4 map), in "
               f"{STATE_UNITS[s]} per unit of the parameter named by tan{k}_param", 0.0,
               init_depends=()) for k in range(N_TAN) for s in STATE_NAMES]
    return tuple(vs)


class HelixPlant(glue.TableSlave):
    """Helical microrobot in two media driven by a rotating permanent magnet (6-DOF RFT)."""

    VARIABLES = _variables()
    description = ("6-DOF resistive-force-theory model of a magnetic helical microrobot swimming "
                   "across a fluid/fluid or fluid/gel interface, with its forward sensitivity ODE")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=2.0, step_size=0.01)
    STATE_ATTRIBUTES = ("_x", "_T", "_mag", "_tmag", "_n_rhs")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._x = None
        self._mag = None
        self._T = None
        self._tmag = None  # the internal magnet's tangent columns (internal_magnet only)
        self._n_rhs = 0
        self._integ = None
        self._jac_buffers = (np.empty(6), np.zeros((6, K.NZ)), np.zeros(K.N_AUX))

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
        problems += physics.tangent_problems([self.v[f"tan{k}_param"] for k in range(N_TAN)],
                                             _REAL_PARAMETERS)
        if not problems and abs(math.cos(self.v["beta0"])) < 1e-6:
            problems.append(f"beta0 = {self.v['beta0']!r} is at the Euler-angle singularity")
        return problems

    def setup(self) -> None:
        self._refined_warned = False
        model = PlantModel(self.plant_params())
        self._integ = PlantIntegrator(model, [self.v[f"{s}0"] for s in STATE_NAMES], (),
                                      [self.v[f"tan{k}_param"] for k in range(N_TAN)])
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
        vec = lambda *names: np.array([v[n] for n in names])  # noqa: E731
        mag = MagnetState(vec("magnet_x", "magnet_y", "magnet_z"), vec("magnet_vx", "magnet_vy", "magnet_vz"),
                          vec("magnet_mx", "magnet_my", "magnet_mz"), vec("magnet_wx", "magnet_wy", "magnet_wz"))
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

    def _substeps(self, t: float, h: float, mag: MagnetState) -> int:
        """The RK4 substeps for this step: ceil(h / max_step), refined when the dynamics are
        faster than that substep allows (the spectral radius of the exact state Jacobian at the
        step start times the substep kept at most :data:`RK4_LIMIT`: low viscosities, a magnet
        close to the robot).  More than ``max_substeps`` is refused before the step is taken
        (the state stays).  The Jacobian costs one right-hand-side evaluation; its row-sum norm
        bounds the spectral radius, so the eigenvalues are computed only when that bound is
        large, and in the usual case n = ceil(h / max_step) as without the check."""
        max_step, cap = self.v["max_step"], self.v["max_substeps"]
        n = max(1, math.ceil(h / max_step - 1e-9))
        if n > cap:
            raise glue.FmuInputError(f"max_step = {max_step!r} s needs {n} RK4 substeps for the "
                                     f"communication step h = {h!r} s (max_substeps = {cap})")
        g, J, aux = self._jac_buffers
        x = self._x
        model = self._integ.model
        status = K.rhs(x, np.ascontiguousarray(mag.pos, float), np.ascontiguousarray(mag.moment, float),
                       np.ascontiguousarray(mag.spin, float), model.arrays, True, False, g, J, aux)
        if status != K.OK:  # the magnet at the robot's head, the Euler-angle singularity
            try:
                model.raise_status(status, x, mag.pos)
            except (ValueError, ArithmeticError) as exc:
                raise glue.FmuInputError(str(exc)) from None
        A = J[:, :6]
        if not np.abs(A).sum(axis=1).max() * (h / n) > RK4_LIMIT:  # the bound; NaN is left to the kernel
            return n
        rate = float(np.abs(np.linalg.eigvals(A)).max())
        if not rate * (h / n) > RK4_LIMIT:
            return n
        need = math.ceil(rate * h / RK4_REFINED)
        if need <= cap:
            if not self._refined_warned:
                self._refined_warned = True
                self.log(f"{self.instance_name}: t = {t!r} s: dynamics faster than max_step = {max_step!r} s "
                         f"allows (|lambda| = {rate:.4g} 1/s): the RK4 substeps are refined to {need} in "
                         f"this step (|lambda| dt <= {RK4_REFINED}) to stay stable; for accuracy set "
                         f"max_step <= {0.2 / rate:.3g} s (reported once)", Fmi2Status.warning)
            return need
        pabs, _, dist = model.magnet_and_head(x, mag.pos)
        raise glue.FmuInputError(
            f"the integrator cannot follow the dynamics: their fastest rate is |lambda| = "
            f"{rate:.4g} 1/s (time constant {1.0 / rate:.3g} s), which needs {need} RK4 substeps "
            f"(|lambda| dt <= {RK4_REFINED}) in the step h = {h!r} s, more than max_substeps = {cap}; "
            f"magnet at {pabs.tolist()} m, distance {dist:.4g} m from the robot's head "
            f"(a smaller communication step or a larger max_substeps would follow it)")

    def step(self, t: float, h: float) -> None:
        if self._mag is not None:
            mag, tan = self._mag, self._tmag
        else:
            mag = self._read_magnet()
            tan = self._read_tangents(mag)
        n = self._substeps(t, h, mag)
        integ = self._integ
        integ.x, integ.T, integ.n_rhs = self._x, self._T, self._n_rhs
        integ.advance(h, mag, n, tan)
        # the internal magnet carries its derivatives on; for the outputs the state suffices
        end = mag.advanced(h, derivatives=self._mag is not None)
        if self._mag is not None:
            self._mag = end
            self._tmag = tan.advanced(h) if tan is not None else None
        self._x, self._T, self._n_rhs = integ.x, integ.T, integ.n_rhs
        self._publish(end)

    def _publish_state(self) -> None:
        self.v.update(zip(STATE_NAMES, self._x.tolist()))
        self.v.update(zip(_TAN_OUTPUT_NAMES, self._T.T.ravel().tolist()))

    def _publish(self, mag: MagnetState) -> None:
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


#: output names in the order _publish packs them
_VECTOR_OUTPUTS = (STATE_NAMES + ("vx", "vy", "vz", "wx", "wy", "wz", "axis_x", "axis_y", "axis_z",
                                  "Bx", "By", "Bz", "field_rate_x", "field_rate_y", "field_rate_z",
                                  "Fm_x", "Fm_y", "Fm_z"))
#: the directions' input tangents, k-major in MAGNET order, and their state tangents, k-major
_TAN_INPUT_NAMES = tuple(f"tan{k}_{n}" for k in range(N_TAN) for n in MAGNET_NAMES)
_TAN_OUTPUT_NAMES = tuple(f"tan{k}_{s}" for k in range(N_TAN) for s in STATE_NAMES)
#: the Real parameters (for the message refusing one as a tangent direction)
_REAL_PARAMETERS = frozenset(n for n, *_ in GEOMETRY + REALS + INITIAL)
