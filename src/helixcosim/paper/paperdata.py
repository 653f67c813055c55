"""The paper's numbers as data: every quantity of Venezian & Khalil that the reproduction compares.

One table (:data:`PAPER`, rows :class:`PaperValue`), read from the paper's text and figures, in SI
units, with the tolerance of each comparison and the one-line reason shown when ours differs.  It
is used by the report (:mod:`helixcosim.paper.report`), the JSON and the tests; a new quantity
of the paper goes here, its measurement in :mod:`helixcosim.paper.measure` and its row text in
:mod:`helixcosim.paper.report`.  This module imports nothing of ours.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PaperValue", "PAPER"]


@dataclass(frozen=True)
class PaperValue:
    """One number (or trend) reported by the paper.

    ``paper`` is in SI units (``unit``); a trend is ``True`` with ``unit = ""``.  ``show`` says how
    the report prints it: "mm/s", "mm", "%", "Hz", "rad/s", "ratio" or "trend".
    """
    key: str
    figure: str
    quantity: str
    paper: float | bool
    unit: str
    show: str
    source: str
    #: "agrees" when |ours / paper - 1| <= tol (a trend: when it holds); None: not comparable
    tol: float | None = 0.2
    #: the one-line reason shown when ours differs (or, with tol None, why it is not comparable)
    why: str = ""


PAPER: tuple[PaperValue, ...] = (
    PaperValue("fig2.speed_eta1", "Fig. 2", "mean speed in eta1 = 5 Pa s, f = 5 Hz", 5.02e-3, "m/s",
               "mm/s", "Fig. 2a and text: 'the average swimming speed is 5.02 mm/s'",
               tol=0.2, why="the paper gives neither its drag coefficients nor its head model; Lighthill's coefficients and an equal-volume sphere give 0.64-0.92 mm per field turn, the paper's 1.0"),
    PaperValue("fig2.speed_eta2", "Fig. 2", "mean speed in eta2 = 10 Pa s, f = 5 Hz", 3.16e-3, "m/s",
               "mm/s", "Fig. 2a: 'decreases to 3.16 mm/s after crossing the interface'",
               tol=0.2, why="our robot is past step-out in 10 Pa s at 5 Hz (a Stokes model halves the step-out frequency when the viscosity doubles); the paper's keeps swimming at 63 % of its oil speed"),
    PaperValue("fig2.wobble_drops", "Fig. 2", "y-z wobble amplitude drops after the interface", True, "",
               "trend", "Fig. 2b: 'the amplitude of the periodic solution decreases'"),
    PaperValue("fig3.sync_3hz_eta1", "Fig. 3", "3 Hz, eta1: in sync (mean robot / field rotation rate)",
               1.0, "1", "ratio", "Fig. 3a: 'S_r and S_h are identical regardless of the viscosity'", tol=0.05),
    PaperValue("fig3.sync_3hz_eta2", "Fig. 3", "3 Hz, eta2 = 9 Pa s: in sync (mean robot / field rate)",
               1.0, "1", "ratio", "Fig. 3a: 'regardless of the viscosity'",
               tol=0.05, why='our step-out frequency in 9 Pa s is just below 3 Hz (fig3.stepout_eta2)'),
    PaperValue("fig3.spectra_5hz", "Fig. 3", "5 Hz: S_r below S_h by", 0.005, "1", "%",
               "Fig. 3b: 'S_r is less than S_h by 0.5 %'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.spectra_7hz", "Fig. 3", "7 Hz: S_r below S_h by", 0.062, "1", "%",
               "Fig. 3c: 'by 6.2 %'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.spectra_10hz", "Fig. 3", "10 Hz, eta1: S_r below S_h by", 0.32, "1", "%",
               "Fig. 3d: 'by 32.0 % for eta1'",
               tol=None, why="the paper does not define 'S_r is less than S_h by x %'"),
    PaperValue("fig3.peak_10hz_eta2", "Fig. 3", "10 Hz: robot's spectral peak after the interface", 2.7,
               "Hz", "Hz", "Fig. 3d: 'the power spectrum at 2.7 Hz' in the high-viscosity fluid",
               tol=0.1, why='our robot is past step-out at 10 Hz already in eta1, so its rate beats at the slip frequency, not near 2.7 Hz'),
    PaperValue("fig3.stepout_eta2", "Fig. 3", "step-out frequency in eta2 = 9 Pa s (the 2.7 Hz peak read "
               "as step-out)", 2.7, "Hz", "Hz", "Fig. 3d text: 'cannot rotate in sync ... reaching "
               "step-out frequency'",
               tol=0.1, why='the paper reads its value from a spectral peak; ours is measured by bisection on the frequency'),
    PaperValue("fig4.rmse_grows_f", "Fig. 4", "Eq. 12 RMSE grows with f", True, "", "trend",
               "Fig. 4 and text: 'the error increases with ... f'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_grows_p", "Fig. 4", "Eq. 12 RMSE grows with p", True, "", "trend",
               "Fig. 4 caption: 'the RMSE increases with p'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_grows_eta0", "Fig. 4", "Eq. 12 RMSE grows with eta0 = eta2/eta1", True, "",
               "trend", "Fig. 4 caption: 'the RMSE increases with ... eta0'",
               tol=0.0, why='the trend does not hold in our grid'),
    PaperValue("fig4.rmse_5hz", "Fig. 4", "Eq. 12 RMSE at f = 5 Hz", 20.0, "rad/s", "rad/s",
               "text: 'For f = 5 Hz, the errors are already substantial (~20 rad/s)'",
               tol=0.3, why='our grid runs meet the interface within 0.5 s and include the stepped-out part in eta2, which raises the RMSE'),
    PaperValue("fig7.speed_max_oil", "Fig. 7", "2 Hz: maximum speed in oil", 2.5e-3, "m/s", "mm/s",
               "Fig. 7c and text: 'maximum swimming speed of 2.5 mm/s at t = 7 s'",
               tol=0.2, why="the maximum of a camera-tracked speed is set by the cameras' noise as much as by the robot"),
    PaperValue("fig7.speed_gel", "Fig. 7", "2 Hz: speed in gel", 0.5e-3, "m/s", "mm/s",
               "Fig. 7c: 'reaching 0.5 mm/s' in the viscoelastic medium",
               tol=0.2, why="our oil speed is lower than the paper's (fig7.speed_max_oil); the gel/oil ratio is the fitted one (fig7.speed_ratio_gel)"),
    PaperValue("fig7.speed_ratio_gel", "Fig. 7", "2 Hz: gel / oil speed (calibration)", 0.2, "1", "ratio",
               "Fig. 7c: 2.5 mm/s in the oil, 'reaching 0.5 mm/s' in the gel",
               tol=0.2, why="the gel modulus E_gel is calibrated on this ratio, for the plant alone in steady swimming; the co-simulation adds the crossing and the cameras"),
    PaperValue("fig7.box_dy", "Fig. 7", "2 Hz: wobble box, delta y", 22.1e-3, "m", "mm",
               "Fig. 7b text: 'rectangular region with edge length delta y = 22.1 mm'",
               tol=0.25, why="the box includes the sideways drift, which the paper's hand-moved magnet sets and ours does not reproduce"),
    PaperValue("fig7.box_dz", "Fig. 7", "2 Hz: wobble box, delta z", 7.2e-3, "m", "mm",
               "Fig. 7b text: 'delta z = 7.2 mm'",
               tol=0.25, why="the box's height is mostly the rise towards the magnet (fig7.rise) plus the wobble"),
    PaperValue("fig7.rise", "Fig. 7", "2 Hz: height above the start when crossing the interface", 7e-3,
               "m", "mm", "§4.2: 'it crosses the interface at a height of 7 mm'",
               tol=0.25, why="the rise is the balance of the magnet's pull and the robot's weight and nose-down swimming, sensitive to the head's position and the field"),
    PaperValue("fig8.speed_max_oil", "Fig. 8", "3 Hz: maximum speed in oil", 2.71e-3, "m/s", "mm/s",
               "text: 'reaches maximum speed of 2.71 mm/s at t = 7 s'",
               tol=0.2, why="the maximum of a camera-tracked speed is set by the cameras' noise as much as by the robot"),
    PaperValue("fig8.speed_gel", "Fig. 8", "3 Hz: speed in gel", 0.75e-3, "m/s", "mm/s",
               "Fig. 8c caption: 'decreasing to 0.75 mm/s'",
               tol=0.2, why="our oil speed is lower than the paper's (fig8.speed_max_oil); the gel/oil ratio is predicted (fig8.speed_ratio_gel)"),
    PaperValue("fig8.speed_ratio_gel", "Fig. 8", "3 Hz: gel / oil speed (prediction)", 0.75e-3 / 2.71e-3, "1",
               "ratio", "Fig. 8: 2.71 mm/s in the oil, 'decreasing to 0.75 mm/s' in the gel",
               tol=0.2, why="a prediction of the gel model calibrated at 2 Hz; it depends on the gel's viscosity at 3 Hz, which the paper does not give (we interpolate 3.32 Pa s)"),
    PaperValue("fig8.speed_min_gel", "Fig. 8", "3 Hz: minimum speed in gel", 0.2e-3, "m/s", "mm/s",
               "text: 'minimum speed of 0.2 mm/s is measured at t = 34 s'",
               tol=0.2, why="at gel speeds the extremes of the tracked speed are set by the cameras' noise (0.2 mm per frame)"),
    PaperValue("fig8.speed_max_gel", "Fig. 8", "3 Hz: maximum speed in gel", 1.44e-3, "m/s", "mm/s",
               "text: 'the maximum speed in the gelatin phantom is 1.44 mm/s (at t = 77 s)'",
               tol=0.2, why="at gel speeds the extremes of the tracked speed are set by the cameras' noise (0.2 mm per frame)"),
    PaperValue("fig8.box_dy", "Fig. 8", "3 Hz: wobble box, delta y", 19.2e-3, "m", "mm",
               "Fig. 8b text: 'delta y = 19.2 mm'",
               tol=0.25, why="the box includes the sideways drift, which the paper's hand-moved magnet sets and ours does not reproduce"),
    PaperValue("fig8.box_dz", "Fig. 8", "3 Hz: wobble box, delta z", 11e-3, "m", "mm",
               "Fig. 8b text: 'delta z = 11 mm'",
               tol=0.25, why="the box's height is mostly the rise towards the magnet (fig8.rise) plus the wobble"),
    PaperValue("fig8.rise", "Fig. 8", "3 Hz: height above the start when crossing the interface", 12e-3,
               "m", "mm", "§4.2: 'the helical robot reaches the interface at 12 mm'",
               tol=0.25, why="the rise is the balance of the magnet's pull and the robot's weight and nose-down swimming, sensitive to the head's position and the field"),
)
