"""The figures of the reproduction and the extended studies, in one style.

One convention for every figure: ``DPI`` dots per inch; a width of ``WIDTH`` inches for one
column of panels and ``WIDE`` for a row of several; ``ROW_HEIGHT`` inches per row of panels plus
``TITLE_HEIGHT`` for the titles; constrained layout; titles at ``TITLE_SIZE`` points, legends at
``LEGEND_SIZE``. Figures are ``matplotlib.figure.Figure`` objects (no pyplot, no backend switch),
so nothing global changes and it runs headless.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from jaxforce.experiments.config import FIXED_K_ENV, PAPER_SETTLE_ITERATION, RETUNED_K_ENV
from jaxforce.experiments.results import ExtendedResults, PaperResults
from jaxforce.experiments.store import write_atomic
from jaxforce.simulate import Trajectory

DPI = 150
WIDTH = 7.0  # in, one column of panels
WIDE = 13.0  # in, a row of several panels
ROW_HEIGHT = 3.6  # in per row of panels
TITLE_HEIGHT = 0.6  # in
TITLE_SIZE = 9
LEGEND_SIZE = 7

PAPER_FIGURES = {
    "fig3": "fig3_fitness.png",
    "fig4": "fig4_force_k500.png",
    "fig5": "fig5_position_k500.png",
    "fig6": "fig6_force_k1000.png",
    "fig7": "fig7_fixed_k500.png",
    "fig8": "fig8_fixed_k1000.png",
    "sweep": "sweep.png",
}
EXTENDED_FIGURES = {"robust": "robust.png", "switch": "switch.png", "mismatch": "mismatch.png"}


def figure(n_rows: int = 1, n_cols: int = 1, sharex: bool = False) -> tuple[Figure, np.ndarray]:
    """Returns (Figure, (n_rows, n_cols) array of Axes) in the house style."""
    size = (WIDTH if n_cols == 1 else WIDE, ROW_HEIGHT * n_rows + TITLE_HEIGHT)
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False, sharex=sharex)
    return fig, axes


def _finish(ax: Axes, title: str = "", loc: str = "best") -> None:
    if title:
        ax.set_title(title, fontsize=TITLE_SIZE)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=LEGEND_SIZE, loc=loc)  # type: ignore[call-overload]


def params_label(p: Sequence[float]) -> str:
    """Returns '(m, b, k) = (… kg, … N s/m, … N/m)'."""
    return f"(m, b, k) = ({p[0]:.3g} kg, {p[1]:.3g} N s/m, {p[2]:.3g} N/m)"


def params_text(p: Sequence[float]) -> str:
    """Returns '(m, b, k)' with three significant digits."""
    return f"({p[0]:.3g}, {p[1]:.3g}, {p[2]:.3g})"


def _nan(values: Sequence[float]) -> np.ndarray:
    """Returns the values with non-finite ones as NaN (not drawn)."""
    v = np.asarray(values, dtype=float)
    return np.where(np.isfinite(v), v, np.nan)


def _row(tree: Any, i: int) -> Any:
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], tree)


# ------------------------------------------------------------------------------------------
# single responses (also ``jaxforce simulate --plot`` and the notebooks)


def force_figure(
    traj: Trajectory, title: str, overlay: Trajectory | None = None, overlay_label: str = ""
) -> Figure:
    """Returns a Figure of the contact force f(t) with f_r(t) and f_d (paper Fig. 4, 6–8)."""
    fig, axes = figure()
    ax = axes[0, 0]
    t = np.asarray(traj.t)
    ax.plot(t, traj.f, color="C0", lw=1.6, label="contact force f")
    ax.plot(t, traj.f_ref, color="C1", ls="--", lw=1.2, label="reference f_r = Gr(s) f_d")
    ax.axhline(float(traj.f_desired), color="0.4", ls=":", lw=1.0, label=f"f_d = {float(traj.f_desired):g} N")
    if overlay is not None:
        ax.plot(overlay.t, overlay.f, color="C2", lw=1.0, alpha=0.8, label=overlay_label)
    ax.set(xlabel="time t (s)", ylabel="force (N)", xlim=(t[0], t[-1]))
    _finish(ax, title, "lower right")
    return fig


def position_figure(traj: Trajectory, k_env: float, title: str) -> Figure:
    """Returns a Figure of the tool x(t) with x_wall, the ramp x_r, the command x_c and the
    expected rest x_wall + f_d/k_env (paper Fig. 5)."""
    fig, axes = figure()
    ax = axes[0, 0]
    t = np.asarray(traj.t)
    x_wall, f_d = float(traj.x_wall), float(traj.f_desired)
    ax.plot(t, traj.tool[:, 0], color="C0", lw=1.6, label="tool x")
    ax.plot(t, traj.x_ref, color="C1", ls="--", lw=1.2, label="approach ramp x_r")
    ax.plot(t, traj.x_cmd, color="C3", lw=0.9, alpha=0.8, label="commanded x_c = x_r + Δx")
    ax.axhline(x_wall, color="0.3", lw=1.0, label=f"wall x_e = {x_wall:g} m")
    if k_env > 0:
        ax.axhline(
            x_wall + f_d / k_env,
            color="0.4",
            ls=":",
            lw=1.0,
            label=f"x_e + f_d/k_env = {x_wall + f_d / k_env:.3f} m",
        )
    ax.set(xlabel="time t (s)", ylabel="x position (m)", xlim=(t[0], t[-1]))
    _finish(ax, title, "lower right")
    return fig


def response_figure(traj: Trajectory, k_env: float, params: Sequence[float]) -> Figure:
    """Returns a two-panel Figure (force, position) of one simulation (``jaxforce simulate --plot``)."""
    fig, axes = figure(2, 1, sharex=True)
    t = np.asarray(traj.t)
    a, b = axes[0, 0], axes[1, 0]
    a.plot(t, traj.f, lw=1.6, label="contact force f")
    a.plot(t, traj.f_ref, ls="--", lw=1.2, label="reference f_r")
    a.axhline(float(traj.f_desired), color="0.4", ls=":", label=f"f_d = {float(traj.f_desired):g} N")
    a.set(ylabel="force (N)", xlim=(t[0], t[-1]))
    _finish(a, f"k_env = {k_env:g} N/m\n{params_label(params)}", "lower right")
    b.plot(t, traj.tool[:, 0], lw=1.6, label="tool x")
    b.plot(t, traj.x_ref, ls="--", lw=1.2, label="ramp x_r")
    b.axhline(float(traj.x_wall), color="0.3", lw=1.0, label=f"wall x_e = {float(traj.x_wall):g} m")
    b.set(xlabel="time t (s)", ylabel="x position (m)")
    _finish(b, "", "lower right")
    return fig


# ------------------------------------------------------------------------------------------
# the reproduction


def fitness_figure(results: PaperResults, history_gbest: dict | None = None) -> Figure:
    """Returns Fig. 3: gbest ISE per PSO iteration (k_env = 500) with the swarm's mean, for restart
    0 of each variant, and thin lines for the other restarts (``history_gbest``: variant ->
    (restarts, iters + 1) array, when given)."""
    fig, axes = figure()
    ax = axes[0, 0]
    colours = {"standard": "C0", "paper": "C3"}
    for run in results.convergence:
        colour = colours.get(run.variant, "C1")
        for h in (history_gbest or {}).get(run.variant, ())[1:]:
            ax.plot(np.arange(len(h)), _nan(h), color=colour, lw=0.6, alpha=0.3)
        it = np.arange(len(run.history_gbest))
        ax.plot(
            it,
            _nan(run.history_gbest),
            color=colour,
            lw=2.0,
            marker="o",
            ms=3,
            label=f"{run.variant} PSO gbest (restart 0): {params_text(run.params)}",
        )
        ax.plot(
            it,
            _nan(run.history_mean),
            color=colour,
            lw=1.0,
            ls=":",
            label=f"{run.variant} PSO swarm mean (finite ISE; gap: every particle failed)",
        )
        if run.settle_iteration is not None:
            ax.axvline(
                run.settle_iteration,
                color=colour,
                lw=0.8,
                ls="--",
                alpha=0.6,
                label=f"{run.variant} PSO settled (within 1 %): iteration {run.settle_iteration}",
            )
    ax.axvline(
        PAPER_SETTLE_ITERATION,
        color="0.3",
        lw=1.0,
        ls="-.",
        label=f"paper: settled at iteration {PAPER_SETTLE_ITERATION}",
    )
    if history_gbest and results.config.n_seeds > 1:
        ax.plot([], [], color="0.5", lw=0.6, alpha=0.5, label="other restarts (gbest)")
    ax.set_yscale("log")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.set(xlabel="PSO iteration (0 = initial swarm)", ylabel="fitness ISE = ∫(f_r − f)² dt (N² s)")
    main = results.convergence[-1]
    _finish(
        ax,
        f"Fig. 3 — PSO fitness, k_env = {FIXED_K_ENV:g} N/m; {main.variant} PSO restart 0 →\n"
        f"{params_label(main.params)}",
        "upper right",
    )
    return fig


def sweep_figure(results: PaperResults) -> Figure:
    """Returns the sweep figure: ISE, overshoot and the tuned gains against k_env (log axes)."""
    fig, axes = figure(1, 3)
    rows = results.rows
    ks = np.array([r.k_env for r in rows])
    a, b, c = axes[0]
    a.plot(
        ks,
        _nan([r.fixed.metrics.ise for r in rows]),
        "s-",
        color="C3",
        label=f"fixed (tuned at {FIXED_K_ENV:g} N/m)",
    )
    a.plot(
        ks,
        _nan([r.adaptive.metrics.ise for r in rows]),
        "o-",
        color="C0",
        label="adaptive (standard PSO, re-tuned)",
    )
    stats = [("standard", [r.standard for r in rows], "C0")]
    if results.config.variant != "standard":
        stats.append((results.config.variant, [r.comparison for r in rows], "C1"))
    for name, st, colour in stats:
        a.plot(
            ks,
            _nan([s.median_ise for s in st]),
            "^--",
            color=colour,
            lw=0.9,
            alpha=0.8,
            label=f"{name} PSO, median of restarts",
        )
        a.plot(
            ks,
            _nan([s.best_ise for s in st]),
            "v:",
            color=colour,
            lw=0.9,
            alpha=0.8,
            label=f"{name} PSO, best of restarts",
        )
    a.set(yscale="log", ylabel="ISE (N² s)")
    b.plot(ks, _nan([r.fixed.metrics.overshoot_pct for r in rows]), "s-", color="C3", label="fixed")
    b.plot(ks, _nan([r.adaptive.metrics.overshoot_pct for r in rows]), "o-", color="C0", label="adaptive")
    b.set(ylabel="force overshoot (%)")
    P = np.array([r.adaptive.params for r in rows])
    for j, (name, unit) in enumerate((("m", "kg"), ("b", "N s/m"), ("k", "N/m"))):
        c.plot(ks, P[:, j], "o-", label=f"{name} ({unit})")
    c.set(yscale="log", ylabel="tuned parameter (SI units)")
    titles = (
        "ISE vs wall stiffness (failed runs not drawn)",
        "Overshoot of the contact force",
        "Adaptive (m, b, k) per stiffness",
    )
    for ax, title in zip((a, b, c), titles):
        ax.set(xscale="log", xlabel="wall stiffness k_env (N/m)")
        _finish(ax, title)
    fig.suptitle(
        f"Stiffness sweep: fixed gains {params_label(rows[0].fixed.params)} vs PSO re-tuned",
        fontsize=TITLE_SIZE + 1,
    )
    return fig


def paper_figures(
    results: PaperResults, fixed: Trajectory, adaptive: Trajectory, history_gbest: dict | None = None
) -> dict[str, Figure]:
    """Returns {name: Figure} for PAPER_FIGURES, from the results and the fixed/adaptive
    trajectories (leading axis: ``results.config.k_envs``)."""
    ks = results.config.k_envs
    i500, i1000 = ks.index(FIXED_K_ENV), ks.index(RETUNED_K_ENV)
    fp = results.rows[i500].fixed.params
    ap500, ap1000 = results.rows[i500].adaptive.params, results.rows[i1000].adaptive.params
    a500, a1000 = _row(adaptive, i500), _row(adaptive, i1000)
    return {
        "fig3": fitness_figure(results, history_gbest),
        "fig4": force_figure(
            a500, f"Fig. 4 — contact force after PSO tuning, k_env = 500 N/m\n{params_label(ap500)}"
        ),
        "fig5": position_figure(
            a500, 500.0, f"Fig. 5 — tool position, PSO-tuned, k_env = 500 N/m\n{params_label(ap500)}"
        ),
        "fig6": force_figure(
            a1000, f"Fig. 6 — contact force, re-tuned by PSO, k_env = 1000 N/m\n{params_label(ap1000)}"
        ),
        "fig7": force_figure(
            _row(fixed, i500),
            f"Fig. 7 — fixed impedance (tuned here, so = Fig. 4), k_env = 500 N/m\n{params_label(fp)}",
        ),
        "fig8": force_figure(
            _row(fixed, i1000),
            f"Fig. 8 — fixed impedance (tuned at 500 N/m), k_env = 1000 N/m\n{params_label(fp)}",
            overlay=a1000,
            overlay_label=f"re-tuned at 1000 N/m (Fig. 6): {params_text(ap1000)}",
        ),
        "sweep": sweep_figure(results),
    }


# ------------------------------------------------------------------------------------------
# the extended studies


def robust_figure(results: ExtendedResults) -> Figure:
    """Returns the ISE per stiffness of the fixed, robust and per-stiffness gains."""
    fig, axes = figure()
    ax = axes[0, 0]
    r = results.robust
    for curve in r.curves:
        ax.plot(r.k_envs, _nan(curve.ise), marker="o", label=f"{curve.name.replace('_', ' ')}")
    ax.set(xscale="log", yscale="log", xlabel="wall stiffness k_env (N/m)", ylabel="ISE (N² s)")
    _finish(ax, "Robust vs fixed vs per-stiffness gains (failed runs not drawn)")
    return fig


def switch_figure(results: ExtendedResults, traj: Trajectory) -> Figure:
    """Returns the contact force of the three controllers and the adapter's k̂ through the switch."""
    s = results.switch
    fig, axes = figure(2, 1, sharex=True)
    ax1, ax2 = axes[0, 0], axes[1, 0]
    t = np.asarray(traj.t[1])
    ax1.plot(t, np.asarray(traj.f_ref[0]), "k--", lw=1, label="f_r")
    for i, run in enumerate(s.runs):
        ax1.plot(
            t,
            np.asarray(traj.f[i]),
            lw=1.2,
            label=f"{run.name} (ISE after the switch {run.post_switch_ise:.3g} N² s)",
        )
    ax1.axvline(s.switch_time, color="grey", lw=0.8)
    ax1.set(ylabel="contact force (N)")
    _finish(ax1, f"Wall {s.k_before:g} → {s.k_after:g} N/m at t = {s.switch_time:g} s")
    ax2.plot(t, np.asarray(traj.k_hat[1]), label="k̂ (RLS, adaptive controller)")
    ax2.plot(t, np.where(t >= s.switch_time, s.k_after, s.k_before), "k--", lw=1, label="true k_env")
    ax2.set(xlabel="time t (s)", ylabel="k_env (N/m)")
    _finish(ax2)
    return fig


def mismatch_figure(results: ExtendedResults) -> Figure:
    """Returns the ISE of each gain set under each plant/sensor condition (bars, log scale)."""
    m = results.mismatch
    fig, axes = figure()
    ax = axes[0, 0]
    width = 0.8 / len(m.sets)
    x = np.arange(len(m.conditions))
    for j, s in enumerate(m.sets):
        ax.bar(x + (j - (len(m.sets) - 1) / 2) * width, _nan(s.ise), width, label=s.name)
    ax.set_xticks(x, m.conditions, rotation=30, ha="right", fontsize=LEGEND_SIZE + 1)
    ax.set(ylabel="ISE (N² s)", yscale="log", xlabel="plant / sensor condition (SI units)")
    _finish(ax, f"Mismatch and noise (k_env = {m.k_env:g} N/m)")
    return fig


def extended_figures(results: ExtendedResults, switch_traj: Trajectory) -> dict[str, Figure]:
    """Returns {name: Figure} for EXTENDED_FIGURES."""
    return {
        "robust": robust_figure(results),
        "switch": switch_figure(results, switch_traj),
        "mismatch": mismatch_figure(results),
    }


def save(figures: dict[str, Figure], names: dict[str, str], out: Path) -> list[Path]:
    """Writes the figures as PNGs at DPI into ``out``, each atomically (``store.write_atomic``);
    returns their paths."""

    def writer(fig: Figure) -> Callable[[Any], None]:
        return lambda f: fig.savefig(f, format="png", dpi=DPI)

    return [write_atomic(Path(out) / names[name], writer(fig)) for name, fig in figures.items()]


__all__ = [
    "DPI",
    "EXTENDED_FIGURES",
    "PAPER_FIGURES",
    "extended_figures",
    "figure",
    "fitness_figure",
    "force_figure",
    "mismatch_figure",
    "paper_figures",
    "params_label",
    "params_text",
    "position_figure",
    "response_figure",
    "robust_figure",
    "save",
    "sweep_figure",
    "switch_figure",
]
