"""Long file: one drawing function per figure of the paper and the helpers they share.

Figures of a run in the style of Venezian & Khalil (Figs. 2, 3, 4, 5, 7, 8).

Each function draws one figure from recorded columns (the data contract of
:mod:`helixcosim.analysis`: ``cols["time"]`` [s] and ``cols["<component>.<variable>"]``),
writes it as a PNG at 150 dpi and returns the path.  The file is written to a
temporary name in the same folder and then renamed (:func:`helixcosim.cosim.fileio.write_atomic`),
so a reader never sees a half-written figure.  The pixel size is exactly
``figsize × 150`` (no tight bounding box).

matplotlib is imported lazily inside the functions, and only its object-oriented
API with the Agg canvas is used (never :mod:`matplotlib.pyplot`), so importing
this module costs nothing, no display is needed and an interactive session's
backend is left alone.

Plots show lengths in mm, speeds in mm/s, angles in degrees, rates in rad/s and
frequencies in Hz; the data stay in SI.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from helixcosim import analysis as an
from helixcosim.cosim.fileio import write_atomic

__all__ = ["DPI", "fig2_trajectory", "fig3_rates", "fig4_rmse_grid", "fig5_sensitivities",
           "fig78_experiment"]

#: Resolution of every figure [dots per inch].
DPI = 150
#: Colours: medium 1, transition, medium 2; robot, field.
C_M1, C_TR, C_M2 = "tab:blue", "tab:orange", "tab:green"
C_ROBOT, C_FIELD = "tab:blue", "tab:red"
_MAX_POINTS = 20000
_STATE_LABELS = ("x [mm]", "y [mm]", "z [mm]", "α [deg]", "β [deg]", "γ [deg]")
_STATE_SCALE = (1e3, 1e3, 1e3, 180 / math.pi, 180 / math.pi, 180 / math.pi)


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------
def _figure(figsize: tuple[float, float]):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if len(figsize) != 2 or not all(s > 0 for s in figsize):
        raise ValueError(f"figsize = {figsize!r} must be (width, height) > 0 [in]")
    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    fig.get_layout_engine().set(w_pad=0.04, h_pad=0.04)
    return fig


def _save(fig, out: Path) -> Path:
    """Write ``fig`` to ``out`` (PNG) atomically (:func:`helixcosim.cosim.fileio.write_atomic`) and
    return the path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(out, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI))


def _stride(n: int) -> int:
    return max(1, math.ceil(n / _MAX_POINTS))


def _medium_segments(cols: Mapping[str, np.ndarray], prefix: str) -> list[tuple[str, str, np.ndarray]]:
    """(label, colour, mask) for each medium present; one all-True entry without ``tail_fraction``."""
    n = an.column(cols, "time").size
    if f"{prefix}.tail_fraction" not in cols:
        return [("trajectory", C_M1, np.ones(n, bool))]
    masks = an.medium_masks(cols, prefix)
    segs = []
    for key, label, colour in (("medium1", "medium 1", C_M1), ("transition", "crossing", C_TR),
                               ("medium2", "medium 2", C_M2)):
        m = masks[key].copy()
        if m.any():
            m[1:] |= masks[key][:-1]          # join each phase to the next sample
            segs.append((label, colour, m))
    return segs


def _masked(a: np.ndarray, m: np.ndarray) -> np.ndarray:
    return np.where(m, a, np.nan)


def _speed_label(speed: dict[str, Any] | None, key: str) -> str:
    ph = None if speed is None else speed.get(key)
    return "" if ph is None else f", U = {ph['speed_x'] * 1e3:.2f} mm/s"


def _safe_speed(cols, prefix, **kw) -> dict[str, Any] | None:
    if f"{prefix}.tail_fraction" not in cols and kw.get("medium_prefix") is None:
        return None
    try:
        return an.mean_speed_per_medium(cols, prefix, **kw)
    except ValueError:
        return None


def _mark_times(ax, speed: dict[str, Any] | None, t_interface: float | None = None) -> None:
    marks = []
    if speed is not None:
        marks = [(speed.get("t_contact"), "first contact", "--"),
                 (speed.get("t_crossed"), "fully crossed", ":")]
    if t_interface is not None:
        marks.append((t_interface, "CoM at interface", "-."))
    for t, label, ls in marks:
        if t is not None:
            ax.axvline(t, color="0.3", ls=ls, lw=0.9, label=label)


# ---------------------------------------------------------------------------
# Fig. 2: 3-D trajectory and y-z wobble
# ---------------------------------------------------------------------------
def fig2_trajectory(cols: Mapping[str, np.ndarray], out: Path, interface_x: float | None = None,
                    *, prefix: str = "plant", title: str | None = None,
                    figsize: tuple[float, float] = (11.0, 4.8)) -> Path:
    """Fig. 2: the CoM's 3-D trajectory with the interface plane, and its y–z wobble.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results: ``time`` [s], ``<prefix>.x/.y/.z`` [m]; ``tail_fraction``
        (optional) colours the phases and gives the mean speed per medium.
    out : Path
        PNG file to write.
    interface_x : float, optional
        x of the interface plane [m], drawn if given.
    prefix : str
        Component name of the plant.
    title : str, optional
        Figure title.
    figsize : (float, float)
        Size [in]; the PNG is ``figsize × 150`` pixels.

    Returns
    -------
    Path
        ``out``.
    """
    import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3-D projection)

    t = an.column(cols, "time")
    r = np.column_stack([an.column(cols, f"{prefix}.{v}") for v in "xyz"]) * 1e3
    segs = _medium_segments(cols, prefix)
    speed = _safe_speed(cols, prefix)
    s = _stride(t.size)
    fig = _figure(figsize)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    labels = {"medium 1": _speed_label(speed, "medium1"), "medium 2": _speed_label(speed, "medium2")}
    for label, colour, m in segs:
        x, y, z = (_masked(r[:, k], m)[::s] for k in range(3))
        ax3.plot(x, y, z, color=colour, lw=0.8, label=label + labels.get(label, ""))
        ax2.plot(y, z, color=colour, lw=0.8, label=label)
    for ax, pt in ((ax3, r[0]), (ax2, r[0, 1:])):
        ax.plot(*pt, "o", color="red", ms=5, mfc="none", label="start")
    if interface_x is not None:
        ypad = 0.1 * max(np.ptp(r[:, 1]), 1.0)
        zpad = 0.1 * max(np.ptp(r[:, 2]), 1.0)
        Y, Z = np.meshgrid([r[:, 1].min() - ypad, r[:, 1].max() + ypad],
                           [r[:, 2].min() - zpad, r[:, 2].max() + zpad])
        ax3.plot_surface(np.full_like(Y, interface_x * 1e3), Y, Z, color="0.5", alpha=0.25,
                         linewidth=0, shade=False)
        ax3.plot([], [], "s", color="0.5", alpha=0.4, label=f"interface x = {interface_x * 1e3:g} mm")
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    ax3.set_title("(a) trajectory of the CoM")
    ax3.legend(loc="upper left", fontsize=7)
    ax2.set_xlabel("y [mm]")
    ax2.set_ylabel("z [mm]")
    ax2.set_title("(b) CoM in the y–z plane")
    ax2.grid(True, lw=0.3)
    ax2.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, out)


# ---------------------------------------------------------------------------
# Fig. 3: angular velocities and their spectra
# ---------------------------------------------------------------------------
def fig3_rates(runs: Mapping[str, Mapping[str, np.ndarray]], out: Path, *, prefix: str = "plant",
               t_skip: float = an.T_SKIP, window: tuple[float, float] | None = None,
               fmax: float | None = None, title: str | None = None,
               figsize: tuple[float, float] | None = None,
               panel_metrics: Mapping[str, str] | None = None) -> Path:
    """Fig. 3: ω_r (robot, ``wx``) and ω_h (field, ``field_rate_x``) over time, and their spectra.

    One row per run: left, the two angular velocities about the lab x axis over
    time with the interface times marked; right, their power spectra
    (:func:`helixcosim.analysis.spectral_peaks`, mean removed) with the robot's
    peaks marked and the relative difference ‖S_r − S_h‖₁/‖S_h‖₁ in the title.

    Parameters
    ----------
    runs : mapping of str to cols
        Label (e.g. ``"f = 5 Hz"``) to the run's results.
    out : Path
        PNG file to write.
    prefix : str
        Component name of the plant.
    t_skip, window
        Spectral window, as in :func:`helixcosim.analysis.spectral_peaks`.
    fmax : float, optional
        Upper frequency of the spectra [Hz] (default: 3× the highest field peak, at most Nyquist).
    title : str, optional
        Figure title.
    figsize : (float, float), optional
        Size [in] (default: 9.6 wide, 2.2 per run).
    panel_metrics : mapping of str to str, optional
        Label to the text of that row's spectra title, in place of the L1 difference (the
        reproduction report passes its own table's quantities, so figure and table agree).

    Returns
    -------
    Path
        ``out``.
    """
    if not runs:
        raise ValueError("runs is empty: give at least one labelled run")
    n = len(runs)
    fig = _figure(figsize or (9.6, 0.6 + 2.2 * n))
    axes = fig.subplots(n, 2, squeeze=False)
    for row, (label, cols) in enumerate(runs.items()):
        t = an.column(cols, "time")
        wr = an.column(cols, f"{prefix}.wx")
        wh = an.column(cols, f"{prefix}.field_rate_x")
        sp = an.spectral_peaks(cols, prefix, window=window, t_skip=t_skip)
        s = _stride(t.size)
        axl, axr = axes[row]
        axl.plot(t[::s], wh[::s], color=C_FIELD, lw=0.8, label="ω_h (field)")
        axl.plot(t[::s], wr[::s], color=C_ROBOT, lw=0.8, label="ω_r (robot)")
        _mark_times(axl, _safe_speed(cols, prefix))
        axl.set_ylabel("ω_x [rad/s]")
        axl.set_title(f"{label}: angular velocity about x", fontsize=9)
        axl.grid(True, lw=0.3)
        axl.legend(fontsize=7, loc="upper right")
        f = sp["freqs"]
        top = fmax
        if top is None:
            fpk = sp["peak_field"] or sp["peak_robot"] or 1.0
            top = min(sp["fs"] / 2, 2.5 * fpk)
        sel = f <= top
        axr.plot(f[sel], sp["psd_field"][sel], color=C_FIELD, lw=0.9, label="S_h (field)")
        axr.plot(f[sel], sp["psd_robot"][sel], color=C_ROBOT, lw=0.9, label="S_r (robot)")
        shown: list[float] = []
        for p in sp["peaks_robot"]:
            if (p["freq"] <= top and p["rel_height"] >= 0.05 and len(shown) < 3
                    and all(abs(p["freq"] - q) > 0.04 * top for q in shown)):
                shown.append(p["freq"])
                axr.annotate(f"{p['freq']:.2f} Hz", (p["freq"], p["psd"]), fontsize=7,
                             xytext=(3, 3), textcoords="offset points", color=C_ROBOT)
        rel = sp["rel_diff_l1"]
        metric = (panel_metrics or {}).get(label)
        if metric is not None:
            axr.set_title(f"{label}: {metric}", fontsize=8)
        else:
            axr.set_title(f"{label}: power spectra" + ("" if rel is None else
                                                        f", ‖S_r−S_h‖₁/‖S_h‖₁ = {100 * rel:.1f} %"),
                          fontsize=9)
        axr.set_ylabel("PSD [(rad/s)²/Hz]")
        axr.grid(True, lw=0.3)
        axr.legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("frequency [Hz]")
    if title:
        fig.suptitle(title)
    return _save(fig, out)


# ---------------------------------------------------------------------------
# Fig. 4: RMSE grid
# ---------------------------------------------------------------------------
def fig4_rmse_grid(grid: Sequence[Mapping[str, float]], out: Path, *, title: str | None = None,
                   figsize: tuple[float, float] = (11.0, 3.8)) -> Path:
    """Fig. 4: Eq. 12 RMSE over actuation frequency, one panel per distance p, one line per η0.

    Parameters
    ----------
    grid : sequence of mapping
        One entry per run with keys ``f`` [Hz], ``p`` [m], ``eta_ratio`` (η0 = η2/η1) [1]
        and ``rmse`` [rad/s] (None or NaN for a failed run: left out).
    out : Path
        PNG file to write.
    title : str, optional
        Figure title.
    figsize : (float, float)
        Size [in].

    Returns
    -------
    Path
        ``out``.
    """
    from matplotlib import colormaps

    if not grid:
        raise ValueError("grid is empty: give at least one {f, p, eta_ratio, rmse} entry")
    for i, g in enumerate(grid):
        for key in ("f", "p", "eta_ratio", "rmse"):
            if key not in g:
                raise ValueError(f"grid[{i}] has no key {key!r} (needs f, p, eta_ratio, rmse)")
    ps = sorted({float(g["p"]) for g in grid})
    etas = sorted({float(g["eta_ratio"]) for g in grid})
    cmap = colormaps["viridis"]
    fig = _figure(figsize)
    axes = fig.subplots(1, len(ps), sharey=True, squeeze=False)[0]
    for ax, p in zip(axes, ps):
        for k, eta in enumerate(etas):
            pts = sorted((float(g["f"]), float(g["rmse"])) for g in grid
                         if float(g["p"]) == p and float(g["eta_ratio"]) == eta
                         and g["rmse"] is not None and math.isfinite(float(g["rmse"])))
            if pts:
                f, e = zip(*pts)
                ax.plot(f, e, "o-", ms=4, lw=1.0, color=cmap(k / max(1, len(etas) - 1)),
                        label=f"η0 = {eta:g}")
        ax.set_title(f"p = {p * 1e3:g} mm", fontsize=9)
        ax.set_xlabel("f [Hz]")
        ax.grid(True, lw=0.3)
    axes[0].set_ylabel("RMSE(ω_h, ω_r) [rad/s]")
    axes[-1].legend(fontsize=7, loc="upper left")
    fig.suptitle(title or "RMSE between field and robot angular velocity (Eq. 12)")
    return _save(fig, out)


# ---------------------------------------------------------------------------
# Fig. 5: states and normalised sensitivities
# ---------------------------------------------------------------------------
def fig5_sensitivities(t: np.ndarray, states: np.ndarray, S_hat: np.ndarray,
                       names_params: Sequence[str], out: Path, *,
                       title: str | None = None,
                       figsize: tuple[float, float] = (9.6, 10.0)) -> Path:
    """Fig. 5: the six states and their normalised sensitivity functions Ŝ (Eq. 19).

    Left column, the states x, y, z [mm] and α, β, γ [deg] over time (initial state
    marked by a red circle); right column, Ŝ_ij(t) of state i for each parameter j.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Time [s].
    states : ndarray, shape (n, 6)
        (x, y, z) [m] and (α, β, γ) [rad].
    S_hat : ndarray, shape (n, 6, k)
        Normalised sensitivities [1] (see :func:`helixcosim.analysis.normalised_sensitivity`).
    names_params : sequence of str, length k
        Parameter names, e.g. ``("f", "p")``.
    out : Path
        PNG file to write.
    title : str, optional
        Figure title.
    figsize : (float, float)
        Size [in].

    Returns
    -------
    Path
        ``out``.
    """
    t = np.asarray(t, float)
    states = np.asarray(states, float)
    S_hat = np.asarray(S_hat, float)
    n = t.size
    if t.ndim != 1 or n < 2:
        raise ValueError(f"t must be 1-dimensional with at least 2 samples, got shape {t.shape}")
    if states.shape != (n, 6):
        raise ValueError(f"states must have shape ({n}, 6), got {states.shape}")
    k = len(names_params)
    if S_hat.shape != (n, 6, k):
        raise ValueError(f"S_hat must have shape ({n}, 6, {k}) for {k} parameters, got {S_hat.shape}")
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    s = _stride(n)
    fig = _figure(figsize)
    axes = fig.subplots(6, 2, sharex=True)
    letters = "abcdefghijkl"
    for i in range(6):
        axs, axn = axes[i]
        v = states[:, i] * _STATE_SCALE[i]
        axs.plot(t[::s], v[::s], color="k", lw=0.8)
        axs.plot(t[0], v[0], "o", color="red", ms=4, mfc="none")
        axs.set_ylabel(_STATE_LABELS[i])
        axs.set_title(f"({letters[i]}) {_STATE_LABELS[i].split()[0]}", fontsize=8, loc="left")
        axs.grid(True, lw=0.3)
        name = _STATE_LABELS[i].split()[0]
        for j, pname in enumerate(names_params):
            axn.plot(t[::s], S_hat[::s, i, j], color=cmap(j % 10), lw=0.8, label=f"Ŝ(·, {pname})")
        axn.set_ylabel("Ŝ [1]")
        axn.set_ylim(-1.05, 1.05)
        axn.set_title(f"({letters[6 + i]}) sensitivity of {name}", fontsize=8, loc="left")
        axn.grid(True, lw=0.3)
    if k:
        axes[0, 1].legend(fontsize=7, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=min(k, 6),
                          frameon=False, borderaxespad=0.1)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(title or "States and normalised sensitivity functions (Eqs. 18, 19)")
    return _save(fig, out)


# ---------------------------------------------------------------------------
# Figs. 7, 8: experiment-style trajectory and speed through the interface
# ---------------------------------------------------------------------------
def fig78_experiment(cols: Mapping[str, np.ndarray], out: Path, interface_x: float | None = None,
                     *, prefix: str = "plant", pos_names: Sequence[str] = ("x", "y", "z"),
                     medium_prefix: str | None = None, smooth: float = an.SMOOTH,
                     title: str | None = None,
                     figsize: tuple[float, float] = (9.6, 7.2)) -> Path:
    """Figs. 7, 8: top and side views, the y–z wobble box, and the speed through the interface.

    (a) top view x–y and (b) side view x–z with the interface line; (c) the y–z
    plane with the wobble box Δy × Δz; (d) the speed over time — ‖v‖ and v_x from
    a moving central difference over ``smooth`` seconds (as from tracked
    positions), with the interface times marked and the mean speed per medium in
    the legend.

    Parameters
    ----------
    cols : mapping of str to ndarray, each shape (n,)
        The run's results: ``time`` [s] and ``<prefix>.<pos_names>`` [m];
        ``<medium_prefix>.tail_fraction`` (optional) colours the phases.
    out : Path
        PNG file to write.
    interface_x : float, optional
        x of the interface plane [m].
    prefix : str
        Component whose positions are plotted (e.g. ``"tracker"`` with
        ``pos_names=("est_x", "est_y", "est_z")``).
    pos_names : sequence of 3 str
        Position variable names.
    medium_prefix : str, optional
        Component holding ``tail_fraction`` (default: ``prefix``).
    smooth : float
        Window of the speed's central difference [s].
    title : str, optional
        Figure title.
    figsize : (float, float)
        Size [in].

    Returns
    -------
    Path
        ``out``.
    """
    t = an.column(cols, "time")
    r = np.column_stack([an.column(cols, f"{prefix}.{v}") for v in pos_names])
    mp = prefix if medium_prefix is None else medium_prefix
    segs = _medium_segments(cols, mp)
    speed = None
    if f"{mp}.tail_fraction" in cols:
        speed = an.mean_speed_per_medium(cols, prefix, smooth=smooth, pos_names=pos_names,
                                         medium_prefix=mp)
    v = an.smoothed_velocity(t, r, smooth)
    vabs = np.linalg.norm(v, axis=1)
    t_if = None
    if interface_x is not None:
        hit = np.flatnonzero(r[:, 0] >= interface_x) if r[0, 0] < interface_x else \
            np.flatnonzero(r[:, 0] <= interface_x)
        t_if = float(t[hit[0]]) if hit.size else None
    rm = r * 1e3
    s = _stride(t.size)
    fig = _figure(figsize)
    (axa, axb), (axc, axd) = fig.subplots(2, 2)
    for label, colour, m in segs:
        axa.plot(_masked(rm[:, 0], m)[::s], _masked(rm[:, 1], m)[::s], color=colour, lw=0.8, label=label)
        axb.plot(_masked(rm[:, 0], m)[::s], _masked(rm[:, 2], m)[::s], color=colour, lw=0.8, label=label)
        axc.plot(_masked(rm[:, 1], m)[::s], _masked(rm[:, 2], m)[::s], color=colour, lw=0.8, label=label)
    for ax, (i, j) in ((axa, (0, 1)), (axb, (0, 2)), (axc, (1, 2))):
        ax.plot(rm[0, i], rm[0, j], "o", color="red", ms=5, mfc="none", label="start")
        ax.grid(True, lw=0.3)
    if interface_x is not None:
        for ax in (axa, axb):
            ax.axvline(interface_x * 1e3, color="0.4", lw=1.0, ls="--", label="interface")
    tracked = " — camera-tracked" if prefix == "tracker" else ""
    axa.set(xlabel="x [mm]", ylabel="y [mm]", title=f"(a) top view (x–y){tracked}")
    axb.set(xlabel="x [mm]", ylabel="z [mm]", title=f"(b) side view (x–z){tracked}")
    wob = an.wobble_amplitude(cols, prefix, t_skip=0.0, pos_names=pos_names)
    y0, z0 = rm[:, 1].min(), rm[:, 2].min()
    from matplotlib.patches import Rectangle

    axc.add_patch(Rectangle((y0, z0), wob["dy_box"] * 1e3, wob["dz_box"] * 1e3, fill=False,
                            ec="0.3", ls=":", lw=1.0,
                            label=f"Δy × Δz = {wob['dy_box'] * 1e3:.1f} × {wob['dz_box'] * 1e3:.1f} mm"))
    axc.set(xlabel="y [mm]", ylabel="z [mm]", title=f"(c) y–z plane and wobble box{tracked}")
    ss = _stride(t.size)
    axd.plot(t[::ss], vabs[::ss] * 1e3, color="k", lw=0.9, label=f"‖v‖ (over {smooth:g} s)")
    axd.plot(t[::ss], v[::ss, 0] * 1e3, color="tab:purple", lw=0.8, alpha=0.8, label="v_x")
    _mark_times(axd, speed, t_if)
    if speed is not None:
        for key, colour in (("medium1", C_M1), ("medium2", C_M2)):
            ph = speed[key]
            if ph is not None:
                axd.hlines(ph["speed_x"] * 1e3, ph["t_start"], ph["t_end"], colors=colour, lw=2.0,
                           label=f"mean {key[:-1]} {key[-1]}: {ph['speed_x'] * 1e3:.2f} mm/s")
    axd.set(xlabel="time [s]", ylabel="speed [mm/s]", title=f"(d) swimming speed{tracked}")
    axd.grid(True, lw=0.3)
    for ax in (axa, axb, axc, axd):
        ax.legend(fontsize=6)
    if title:
        fig.suptitle(title)
    return _save(fig, out)
