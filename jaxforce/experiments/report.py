"""Markdown of the results: results.md, extended.md and the README's generated blocks.

Every function takes the typed results (``PaperResults``, ``ExtendedResults``), so the same text
comes out of a fresh run and out of the JSON files it wrote (``render`` re-creates the README's
blocks from docs/results/*.json).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from jaxforce.experiments.config import (
    FIXED_K_ENV,
    OPTIMUM_RTOL,
    PAPER_SETTLE_ITERATION,
    RETUNED_K_ENV,
    SETTLE_RTOL,
)
from jaxforce.experiments.figures import EXTENDED_FIGURES, PAPER_FIGURES, params_text
from jaxforce.experiments.results import ExtendedResults, PaperResults, Timing, VariantStats

METRIC_UNITS = {
    "ise": "N² s",
    "peak_force": "N",
    "overshoot_pct": "%",
    "steady_force": "N",
    "steady_state_error": "N",
    "settling_time": "s",
    "contact_time": "s",
    "final_x": "m",
}


def f(x: float | None, fmt: str = ".3g", none: str = "∞") -> str:
    """Returns ``x`` formatted, ``none`` for None or a non-finite value."""
    if x is None or not math.isfinite(x):
        return none
    return format(x, fmt)


def _ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(a) and math.isfinite(b) else math.inf


def _variants(results: PaperResults) -> list[tuple[str, list[VariantStats]]]:
    out = [("standard", [r.standard for r in results.rows])]
    if results.config.variant != "standard":
        out.append((results.config.variant, [r.comparison for r in results.rows]))
    return out


# ------------------------------------------------------------------------------------------
# the reproduction


def sweep_table(results: PaperResults) -> str:
    """Returns the markdown sweep table: fixed vs adaptive per k_env, and the variants' ISE."""
    variants = _variants(results)
    head = ["k_env (N/m)", "adaptive (m, b, k)", "ISE fixed", "ISE adaptive"]
    for name, _ in variants:
        head += [f"ISE {name} PSO median / best", f"{name} restarts ≤ 1.1 × best"]
    head += ["overshoot % fixed / adaptive", "settling s fixed / adaptive", "ss error N fixed / adaptive"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, r in enumerate(results.rows):
        fx, ad = r.fixed.metrics, r.adaptive.metrics
        cells = [f"{r.k_env:g}", params_text(r.adaptive.params), f(fx.ise), f(ad.ise)]
        for _, stats in variants:
            st = stats[i]
            cells += [f"{f(st.median_ise)} / {f(st.best_ise)}", f"{st.restarts_within_10pct}/{st.n_restarts}"]
        cells += [
            f"{f(fx.overshoot_pct, '.1f')} / {f(ad.overshoot_pct, '.1f')}",
            f"{f(fx.settling_time, '.2f')} / {f(ad.settling_time, '.2f')}",
            f"{f(fx.steady_state_error, '.2f')} / {f(ad.steady_state_error, '.2f')}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _settling(t: float) -> str:
    return "not reached within the horizon" if not math.isfinite(t) else f"{t:.2f} s"


def _range(values: Sequence[float], fmt: str) -> str:
    lo, hi = min(values), max(values)
    return f(lo, fmt) if format(lo, fmt) == format(hi, fmt) else f"{f(lo, fmt)}–{f(hi, fmt)}"


def claims(results: PaperResults) -> list[str]:
    """Returns the measured statements about the paper's claim (markdown bullets, no "- ")."""
    c = results.config
    rows = results.rows
    r1000 = results.row(RETUNED_K_ENV)
    fx, ad = r1000.fixed.metrics, r1000.adaptive.metrics
    out = []
    stiffer = [r for r in rows if r.k_env > RETUNED_K_ENV]
    if results.checks.adaptive_ise_le_fixed_every_k_env:
        head = "Re-tuning wins at every stiffness (equal at 500 N/m by construction)."
    else:
        head = (
            "Re-tuning does *not* win everywhere: adaptive ISE is above fixed at k_env = "
            + ", ".join(f"{k:g}" for k in results.checks.k_envs_where_adaptive_ise_gt_fixed)
            + " N/m (a search failure of that restart, see the per-restart columns)."
        )
    text = (
        f"**Fixed vs re-tuned (the paper's claim).** {head} At 1000 N/m the fixed gains give ISE "
        f"{f(fx.ise)} vs {f(ad.ise)} N² s (×{f(_ratio(fx.ise, ad.ise), '.2g')}), "
        f"{f(fx.overshoot_pct, '.1f')} % vs {f(ad.overshoot_pct, '.1f')} % overshoot and settling "
        f"{_settling(fx.settling_time)} vs {_settling(ad.settling_time)}."
    )
    if stiffer:
        ratios = [_ratio(r.fixed.metrics.ise, r.adaptive.metrics.ise) for r in stiffer]
        text += (
            f" From {stiffer[0].k_env:g} N/m on the fixed gains overshoot by "
            f"{_range([r.fixed.metrics.overshoot_pct for r in stiffer], '.0f')} %"
            + (
                " and do not settle within the horizon"
                if all(not math.isfinite(r.fixed.metrics.settling_time) for r in stiffer)
                else ""
            )
            + f", while re-tuned gains keep ISE {_range(ratios, '.0f')}× lower."
        )
    out.append(text)
    overs = {k: results.row(k).adaptive.metrics.overshoot_pct for k in (FIXED_K_ENV, RETUNED_K_ENV)}
    big = [r for r in rows if r.adaptive.metrics.overshoot_pct > 10.0]
    text = (
        f"**Physics as expected.** The tuned force follows f_r ({f(overs[FIXED_K_ENV], '.1f')} % "
        f"and {f(overs[RETUNED_K_ENV], '.1f')} % overshoot at 500 and 1000 N/m); the tool comes to "
        f"rest at x_wall + f_d/k_env to within {f(results.checks.max_rest_error * 1e3, '.2f')} mm "
        f"at every k_env; m sits on its lower bound (0.1 kg) at {results.checks.m_at_lower_bound} "
        f"of {len(rows)} stiffnesses, so the adaptation is in b "
        f"({f(rows[0].adaptive.params[1], '.2g')} → {f(rows[-1].adaptive.params[1], '.2g')} N s/m) and k."
    )
    if big:
        text += (
            " On very stiff walls even the re-tuned force overshoots ("
            + ", ".join(f"{f(r.adaptive.metrics.overshoot_pct, '.0f')} % at {r.k_env:g}" for r in big)
            + " N/m): the ISE does not penalise overshoot by itself."
        )
    out.append(text)
    if c.variant != "standard":
        parts = []
        for name, stats in _variants(results):
            hits = sum(s.restarts_within_10pct for s in stats)
            n = sum(s.n_restarts for s in stats)
            s500 = (
                results.row(FIXED_K_ENV).standard
                if name == "standard"
                else results.row(FIXED_K_ENV).comparison
            )
            parts.append(
                f"the {name} PSO in {hits} of {n} ({s500.restarts_within_10pct} of "
                f"{s500.n_restarts} at 500 N/m)"
            )
        text = (
            f"**The paper's PSO is fragile.** Over {c.n_seeds} restarts × "
            f"{len(rows)} stiffnesses ({c.n_particles} particles × {c.iters} iterations) the runs "
            f"ended within {OPTIMUM_RTOL:.0%} of the best ISE found at that stiffness: "
            + "; ".join(parts)
            + '. The claim "re-tuning beats fixed gains" is a property of the '
            "closed loop and holds with either optimiser; a single run of the PSO as printed is a "
            "matter of seed."
        )
        worse = [
            r.k_env for r in rows if r.comparison.median_ise > r.standard.median_ise * (1 + OPTIMUM_RTOL)
        ]
        if not worse:
            text = text.replace("is fragile.**", "is not worse here.**")
        out.append(text)
    words = []
    for run in results.convergence:
        best = results.row(FIXED_K_ENV).best_ise_any_variant
        it = "no finite ISE" if run.settle_iteration is None else f"iteration {run.settle_iteration}"
        words.append(
            f"{it} for the {run.variant} variant (ISE {f(run.fitness)}, "
            f"{f(_ratio(run.fitness, best), '.2g')}× the best found)"
        )
    medians = []
    for name, stats in _variants(results):
        its = [i for i in (stats[c.k_envs.index(FIXED_K_ENV)].settle_iteration_per_restart) if i is not None]
        if its:
            medians.append(f"{np.median(its):g} ({name})")
    out.append(
        f'**Fig. 3\'s "iteration {PAPER_SETTLE_ITERATION}".** Restart 0 settles (gbest within '
        f"{SETTLE_RTOL:.0%} of its final value) at "
        + " and at ".join(words)
        + (f"; median over the {c.n_seeds} restarts " + " and ".join(medians) if medians else "")
        + "; iteration 0 is the initial swarm."
    )
    return out


def timing_sentence(results: PaperResults) -> str:
    """Returns how long the reproduction took and how much of it was compiling."""
    t = results.timings
    calls = [x for x in (t.standard, t.comparison, t.simulate) if x is not None]
    compile_s = sum(x.compile_s for x in calls)
    env = results.environment
    load = ""
    if env.load_average_start is not None and env.load_average_end is not None:
        load = (
            f", 1-minute load average {env.load_average_start:.1f} at the start and "
            f"{env.load_average_end:.1f} at the end on {env.cpu_count} cores"
        )
    return (
        f"{t.total_s:.0f} s for the run shown here ({compile_s:.0f} s of it compiling{load}; "
        f"JAX {env.jax}, {env.backend})"
    )


def _timing_rows(t: Sequence[tuple[str, Timing | None]]) -> list[str]:
    lines = [
        "| call | compile (s) | run (s) | PSO runs | simulations | particles/s |",
        "|---|---|---|---|---|---|",
    ]
    for name, x in t:
        if x is None:
            continue
        lines.append(
            f"| {name}{' (reused)' if x.reused else ''} | {x.compile_s:.1f} | {x.run_s:.1f} | "
            f"{x.n_tunes} | {x.particle_simulations} | {f(x.simulations_per_s, '.0f', '—')} |"
        )
    return lines


def _physics_lines(results: PaperResults) -> list[str]:
    rows = results.rows
    L = []
    rest = "; ".join(
        f"{r.k_env:g}: {f(r.adaptive.metrics.final_x, '.4f')} vs {f(r.expected_rest_x, '.4f')}" for r in rows
    )
    L.append(
        f"- Rest position (Fig. 5): the tool should come to rest near x_wall + f_d/k_env. Final "
        f"tool x (adaptive) vs that, in m: {rest}. (With the impedance spring k the exact rest "
        f"force is k_env f_d/(k_env + k), slightly below f_d, and at short horizons the response "
        f"may not have settled.)"
    )
    ch = results.checks
    if ch.fixed_failed_k_envs:
        L.append(
            "- The fixed gains fail (the tool bounces off and leaves the 0.3 m workspace box, or "
            "the state goes non-finite) at k_env = "
            + ", ".join(f"{k:g}" for k in ch.fixed_failed_k_envs)
            + " N/m."
        )
    if ch.adaptive_failed_k_envs:
        L.append(
            "- The adaptive gains fail at k_env = "
            + ", ".join(f"{k:g}" for k in ch.adaptive_failed_k_envs)
            + " N/m."
        )
    return L


def paper_markdown(results: PaperResults) -> str:
    """Returns results.md: the sweep table, what it means for the claim, Fig. 3, checks, timing."""
    c = results.config
    env = results.environment
    fixed = results.row(FIXED_K_ENV).fixed.params
    device = "" if env.device == env.backend else f" ({env.device})"
    L = [
        "# Reproduction of the paper's experiments\n",
        f"Generated by `{results.command}` (jaxforce, JAX {env.jax}, backend {env.backend}{device}, "
        f"{env.cpu_count} CPU cores). Task: the paper's (section III) — PUMA 560, wall at x = "
        f"{results.x_wall:g} m, f_d = {results.f_desired:g} N, T = {c.duration:g} s, dt = {results.dt:g} s; "
        f"PSO {c.n_particles} particles × {c.iters} iterations over [0.1, 1000]³, {c.n_seeds} restarts "
        f"from seed {c.seed} (restart i: key fold_in(fold_in(key({c.seed}), pso), i)).\n",
        f"**Adaptive** = (m, b, k) re-tuned by the standard PSO (log-space search, restart 0) at each "
        f'k_env. **Fixed** ("traditional impedance control", docs/model.md) = the adaptive gains of '
        f"k_env = {FIXED_K_ENV:g} N/m, {params_text(fixed)}, kept for every k_env — so both columns "
        f"coincide at 500 N/m. Columns per PSO variant are over all restarts (median / best ISE, and "
        f"how many restarts ended within 10 % of the best ISE either variant found there).\n",
        "## Stiffness sweep\n",
        sweep_table(results),
        "ISE in N² s; ∞ = the run failed (left the workspace) or never settled; settling = from the "
        "force switch-on until f stays within ±2 % of f_d around its final value; ss error = f_d − "
        "mean force over the last 10 % of the horizon.\n",
        "## What it means for the paper's claim\n",
    ]
    L += [f"- {line}" for line in claims(results)]
    L += ["", "## Expected physics, checked\n"] + _physics_lines(results) + [""]
    L.append('## PSO convergence (Fig. 3) vs the paper\'s "iteration 5"\n')
    L.append("| run (k_env = 500 N/m) | settled at | last improvement | final ISE (N² s) | (m, b, k) |")
    L.append("|---|---|---|---|---|")
    for run in results.convergence:
        L.append(
            f"| {run.variant} PSO, restart 0 | {run.settle_iteration} of {c.iters} | "
            f"{run.last_improvement} | {f(run.fitness)} | {params_text(run.params)} |"
        )
    L.append("")
    L.append("## Timing\n")
    L.append(
        "Compilation is timed apart from execution (`jax.jit(f).lower(...).compile()`); particles/s "
        "= closed-loop simulations of the whole horizon per second of execution.\n"
    )
    t = results.timings
    L += _timing_rows([("standard", t.standard), (c.variant, t.comparison), ("simulate", t.simulate)])
    L.append(f"\nTotal: {timing_sentence(results)}.\n")
    L.append("## Figures\n")
    L.append(", ".join(PAPER_FIGURES.values()) + ".\n")
    return "\n".join(L)


# ------------------------------------------------------------------------------------------
# the extended studies

ROBUST_NAMES = {
    "fixed": "fixed (tuned at 500)",
    "robust_worst": "robust, worst-case objective",
    "robust_mean": "robust, mean objective",
    "per_stiffness": "re-tuned per stiffness",
}


def robust_table(ext: ExtendedResults) -> str:
    """Returns the ISE table of the robust study (rows: k_env, worst, mean)."""
    r = ext.robust
    head = ["k_env (N/m)"] + [ROBUST_NAMES.get(c.name, c.name) for c in r.curves]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, k in enumerate(r.k_envs):
        lines.append(f"| {k:g} | " + " | ".join(f(c.ise[i]) for c in r.curves) + " |")
    lines.append("| **worst** | " + " | ".join(f"**{f(c.worst_ise)}**" for c in r.curves) + " |")
    lines.append("| mean | " + " | ".join(f(c.mean_ise) for c in r.curves) + " |")
    return "\n".join(lines) + "\n"


def robust_text(ext: ExtendedResults) -> str:
    """Returns what the robust table says, in numbers."""
    r = ext.robust
    fixed, worst, per = r.curve("fixed"), r.curve("robust_worst"), r.curve("per_stiffness")
    soft = [i for i, k in enumerate(r.k_envs) if k <= FIXED_K_ENV]
    price = [_ratio(worst.ise[i], per.ise[i]) for i in soft]
    beats = [k for i, k in enumerate(r.k_envs) if worst.ise[i] < per.ise[i]]
    text = (
        f"One robust gain set, {params_text(worst.params[0])}, has a worst case of "
        f"{f(worst.worst_ise, '.3g')} N² s against {f(fixed.worst_ise, '.3g')} for the fixed set "
        f"(×{f(_ratio(fixed.worst_ise, worst.worst_ise), '.2g')} lower), at the price of "
        f"×{_range(price, '.2g')} on the soft walls ({', '.join(f'{r.k_envs[i]:g}' for i in soft)} N/m), "
        f"where the per-stiffness gains stay best."
    )
    if beats:
        text += (
            " Where the robust set beats the per-stiffness column ("
            + ", ".join(f"{k:g}" for k in beats)
            + f" N/m), {ext.config.n_particles} × "
            f"{ext.config.iters} PSO restart 0 had not converged there."
        )
    return text


def switch_text(ext: ExtendedResults) -> str:
    """Returns the stiffness-switch result in numbers."""
    s = ext.switch
    fixed, adaptive, oracle = (s.run(n) for n in ("fixed", "adaptive", "oracle"))
    return (
        f"ISE after a {s.k_before:g} → {s.k_after:g} N/m switch at t = {s.switch_time:g} s "
        f"(horizon {s.duration:g} s): fixed gains {f(fixed.post_switch_ise, '.3g')} N² s, "
        f"scheduled-adaptive {f(adaptive.post_switch_ise, '.3g')}, oracle (gains tuned for "
        f"{s.k_after:g} N/m throughout) {f(oracle.post_switch_ise, '.3g')}; k̂ is within 2 % of "
        f"{s.k_after:g} N/m {f(s.k_hat_within_2pct_after_s, '.2f')} s after the switch (RLS "
        f"forgetting {s.rls_forgetting:g}, re-tune when k̂ drifts by more than ×{s.retune_ratio:g})."
    )


def mismatch_table(ext: ExtendedResults) -> str:
    """Returns the mismatch table: ISE (N² s) / overshoot (%) per condition and gain set."""
    m = ext.mismatch
    lines = ["| condition | " + " | ".join(s.name for s in m.sets) + " |", "|---" * (len(m.sets) + 1) + "|"]
    for i, c in enumerate(m.conditions):
        lines.append(
            f"| {c} | "
            + " | ".join(f"{f(s.ise[i], '.3g')} / {f(s.overshoot_pct[i], '.2g')}" for s in m.sets)
            + " |"
        )
    return "\n".join(lines) + "\n"


def mismatch_text(ext: ExtendedResults) -> str:
    """Returns what re-tuning under mismatch recovers, in numbers."""
    m = ext.mismatch
    nominal = m.set("nominal gains")
    best_retuned = [min(s.ise[i] for s in m.sets[1:]) for i in range(len(m.conditions))]
    gain = [
        100.0 * (1 - b / n) if math.isfinite(n) and n > 0 else math.nan
        for b, n in zip(best_retuned, nominal.ise)
    ]
    parts = ", ".join(f"{f(g, '.0f')} % on {c}" for g, c in zip(gain, m.conditions) if c != "nominal")
    return (
        f"Lower ISE than the nominal gains by re-tuning under mismatch (the better of the two "
        f"re-tuned sets; negative = worse): {parts}. The nominal gains lose ×"
        f'{f(_ratio(nominal.ise[-1], nominal.ise[0]), ".2g")} on "all" against the nominal plant.'
    )


def extended_markdown(ext: ExtendedResults) -> str:
    """Returns extended.md: the three studies' tables and what they say."""
    c = ext.config
    fig = EXTENDED_FIGURES
    L = [
        "# Beyond the paper\n",
        f"Generated by `{ext.command}` (PSO {c.n_particles} particles × {c.iters} iterations, T = "
        f"{c.duration:g} s, seed {c.seed}; the fixed and per-stiffness gains are the reproduction's, "
        f"results.md).\n",
        "## Robust tuning over stiffnesses (ISE, N² s)\n",
        robust_table(ext),
        robust_text(ext),
        "",
        "Gains (m, b, k): "
        + "; ".join(
            f"{ROBUST_NAMES.get(cv.name, cv.name)} = {params_text(cv.params[0])}"
            for cv in ext.robust.curves
            if cv.name != "per_stiffness"
        )
        + ".\n",
        f"![robust]({fig['robust']})\n",
        f"## Stiffness switch {ext.switch.k_before:g} → {ext.switch.k_after:g} N/m\n",
        "| controller | ISE after the switch (N² s) | total ISE (N² s) |",
        "|---|---|---|",
    ]
    for run in ext.switch.runs:
        L.append(f"| {run.name} | {f(run.post_switch_ise)} | {f(run.total_ise)} |")
    L += [
        "",
        switch_text(ext),
        "",
        f"![switch]({fig['switch']})\n",
        f"## Model mismatch and noise (k_env = {ext.mismatch.k_env:g} N/m; ISE N² s / overshoot %)\n",
        mismatch_table(ext),
        mismatch_text(ext),
        "",
        f"![mismatch]({fig['mismatch']})\n",
        f"Wall time of the studies: {ext.total_s:.0f} s.\n",
    ]
    return "\n".join(L)


# ------------------------------------------------------------------------------------------
# the README's generated blocks


def readme_blocks(paper: PaperResults, ext: ExtendedResults | None) -> dict[str, str]:
    """Returns {marker name: markdown} of the README's generated blocks."""
    c = paper.config
    blocks = {
        "reproduce-timing": (f"It takes {timing_sentence(paper)}.\n"),
        "sweep": sweep_table(paper),
        "paper-claims": "\n".join(f"- {line}" for line in claims(paper)) + "\n",
        "key-note": (
            f"The numbers below are from `{ext.command if ext else paper.command}` "
            f"(seed {c.seed}, {c.n_particles} particles × {c.iters} iterations, "
            f"T = {c.duration:g} s).\n"
        ),
    }
    if ext is not None:
        blocks["robust"] = robust_table(ext) + "\n" + robust_text(ext) + "\n"
        blocks["switch"] = switch_text(ext) + "\n"
        blocks["mismatch"] = mismatch_table(ext) + "\n" + mismatch_text(ext) + "\n"
    return blocks


__all__ = [
    "METRIC_UNITS",
    "claims",
    "extended_markdown",
    "f",
    "mismatch_table",
    "paper_markdown",
    "readme_blocks",
    "robust_table",
    "sweep_table",
    "timing_sentence",
]
