"""Tuners in ten or more dimensions at an equal cost: PSO alone, PSO + gradient refinement,
vmapped multi-start Adam and evosax CMA-ES, 10 seeds each, on a stiff wall or a sliding task.

Task: ``jf.Task(k_env=5000, duration=T)`` (T = 1 s: contact at ~0.17 s, the impact and the
settling inside it). Space (``SPACE``, 10 entries): the impedance m, b, k; the approach speed
``ramp_slope``; the reference filter's ``ref_time_constant``; where the ramp stops, ``x_goal``;
the joint gains' ``K1_scale`` and ``K2_scale``; the IK's ``ik_gain`` and ``ik_damping``.
Objective: the ISE of eq. (23).

``--task sliding`` (``SLIDING_SPACE``, 12 entries; record ``highdim_sliding.json``): the paper's
wall with friction µ = 0.3 (v_s = 5 mm/s), a 50 mm line at 0.1 m/s after a 0.2 s settle, T = 1.2
s, and the 6-D admittance on x, y, z (x along the travel); the space is the translational axes'
admittance — m, b, k on the normal (z), mass, damping and stiffness on x and y (tangential masses
from 4 kg: lighter ones chatter against the friction, docs/model.md) — plus ``ramp_slope`` and
the ``K1_scale`` and ``K2_scale`` of the joint gains. Objective ``"sliding"``.

Equal cost. Wall time is unreliable on a shared machine, so every method gets the same budget
of *forward-equivalent evaluations*, B: one closed loop counts 1, one gradient step (a forward-
mode derivative in all d directions, ``refine``'s jacfwd) counts c, the CPU-second ratio of a
vmapped gradient step to a vmapped closed loop measured first in the same process (the
``calibration`` case, interleaved repeats). Each method's CPU and wall seconds are recorded
(compile apart), so the equality can be checked.

- ``pso``: ``jf.tune(space=...)``, 20 particles × (B/20 − 1) iterations;
- ``pso+refine``: half the budget to the same PSO, the rest to Adam from its best
  (``refine_steps`` = B/2/c);
- ``multistart-adam``: ``starts`` uniform starts of the search box, Adam (``refine.refine``,
  learning rate 0.05 in log10 / unit-range units) from each, all in one ``jax.vmap``; steps = B /
  (starts · c);
- ``cmaes``: evosax ``CMA_ES`` (its defaults, σ₀ = 0.3) on the search box scaled to the unit cube,
  population 12, B/12 generations, candidates clipped to the cube. Optional: skipped (and listed
  as such) when evosax is missing (``pip install -e ".[peers]"``).

All seeds of a method run in one vmapped, jitted call. The best known value is the lowest ISE
any run of the record reached. Resumable case by case (``harness.cases``). Writes
``benchmarks/results/tuners/highdim.json`` and ``highdim.png``; ``<!-- highdim:table -->`` of
``benchmarks/RESULTS.md`` is rendered from it by ``python benchmarks/render_docs.py``.

    nice -n 19 python benchmarks/tuners_highdim.py                        # the record
    python benchmarks/tuners_highdim.py --tiny --out /tmp/highdim.json    # a smoke test (the test)
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from benchmarks import harness  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "tuners" / "highdim.json"
OUT_SLIDING = OUT.with_name("highdim_sliding.json")
TASKS = ("wall", "sliding")
METHODS = ("pso", "pso+refine", "multistart-adam", "cmaes")
PEERS = {"cmaes": "evosax"}
K_ENV = 5000.0
# (name, lower, upper, scale): ten entries of jf.Space
SPACE = (
    ("m", 0.1, 1000.0, "log"),
    ("b", 0.1, 1000.0, "log"),
    ("k", 0.1, 1000.0, "log"),
    ("ramp_slope", 0.4, 2.0, "linear"),  # contact before 0.25 s: the ISE counts from contact
    ("ref_time_constant", 0.02, 0.5, "log"),
    ("x_goal", 0.59, 0.66, "linear"),
    ("K1_scale", 0.3, 3.0, "log"),
    ("K2_scale", 0.3, 3.0, "log"),
    ("ik_gain", 0.2, 1.0, "linear"),
    ("ik_damping", 1e-4, 0.1, "log"),
)
TINY_SPACE = SPACE[:3] + (("ramp_slope", 0.5, 2.0, "linear"),) + SPACE[4:]  # T = 0.4 s
SLIDING_SPACE = (
    SPACE[:3]
    + tuple(
        (f"{field}_{axis}", low, high, "log")
        for axis in ("x", "y")
        for field, low, high in (("mass", 4.0, 100.0), ("damping", 1.0, 1000.0), ("stiffness", 1.0, 1000.0))
    )
    + (SPACE[3], SPACE[6], SPACE[7])
)
SLIDING_DURATION = 1.2  # s: approach 0.125 s, settle 0.2 s, the line 0.6 s, and holding
PSO_PARTICLES, CMA_POP, LEARNING_RATE = 20, 12, 0.05


def available(method: str) -> bool:
    return method not in PEERS or importlib.util.find_spec(PEERS[method]) is not None


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def space_entries(tiny: bool, kind: str = "wall") -> tuple:
    """Returns the (name, lower, upper, scale) entries searched on the ``kind`` of task."""
    return SLIDING_SPACE if kind == "sliding" else TINY_SPACE if tiny else SPACE


def make_space(tiny: bool, kind: str = "wall"):
    import jaxforce as jf

    return jf.Space(*(jf.Entry(*e) for e in space_entries(tiny, kind)))


def make_task(kind: str, duration: float):
    """Returns the benchmark's Task: the stiff wall, or the sliding task with the 6-D admittance."""
    import jaxforce as jf

    if kind == "wall":
        return jf.Task(k_env=K_ENV, duration=duration)
    return jf.Task(
        friction=jf.Friction(mu=0.3, v_s=0.005),
        path=jf.Line(end=(0.6, -0.1001, 0.0), speed=0.1, accel=1.0),
        admittance=jf.Admittance(mass=(10.0,) * 6, damping=(200.0,) * 6, stiffness=(0.0,) * 6),
        settle=0.2,
        duration=duration,
    )


def problem(tiny: bool, duration: float, kind: str = "wall"):
    """Returns (task, space, swarm fitness of search-box points (n, d) -> (n,), one fitness of
    values (d,) -> (), its args, value bounds)."""
    import jax.numpy as jnp

    from jaxforce import objectives
    from jaxforce.tune import space_fitness_fns

    task = make_task(kind, duration)
    sp = make_space(tiny, kind)
    sp.check(task)
    objective = objectives.ise if kind == "wall" else objectives.OBJECTIVES["sliding"]
    swarm, one = space_fitness_fns(objective, sp.structure)
    dtype = jnp.float32
    base, lower, upper = sp.base_params(dtype), jnp.asarray(sp.lower, dtype), jnp.asarray(sp.upper, dtype)
    return task, sp, swarm, one, base, lower, upper


def timed(fn, *args):
    """Returns (result as NumPy, compile CPU s, run wall s, run CPU s) of jitted ``fn``."""
    import jax

    c0 = cpu_s()
    compiled = jax.jit(fn).lower(*args).compile()
    c1, t1 = cpu_s(), time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return jax.tree.map(np.asarray, out), c1 - c0, time.perf_counter() - t1, cpu_s() - c1


def calibration(tiny: bool, duration: float, kind: str = "wall", n: int = 16, repeats: int = 3) -> dict:
    """Returns c: CPU s of a vmapped gradient step (jacfwd of the ISE in all d directions) over
    CPU s of a vmapped closed loop, each on ``n`` points, medians of interleaved repeats."""
    import jax
    import jax.numpy as jnp

    from jaxforce import space as space_module

    task, sp, swarm, one, base, lower, upper = problem(tiny, duration, kind)
    lo, hi = sp.search_box(jnp.float32)
    u = jax.random.uniform(jax.random.key(0), (n, len(sp.names)), jnp.float32, lo, hi)
    values = space_module.to_values(u, sp.structure, lower, upper)
    fwd = jax.jit(jax.vmap(one, in_axes=(0, None, None)))
    grad = jax.jit(jax.vmap(jax.jacfwd(one), in_axes=(0, None, None)))
    jax.block_until_ready(fwd(values, task, base))
    jax.block_until_ready(grad(values, task, base))
    times: dict[str, list[float]] = {"forward": [], "gradient": []}
    for _ in range(repeats):
        for name, f in (("forward", fwd), ("gradient", grad)):
            c0 = cpu_s()
            jax.block_until_ready(f(values, task, base))
            times[name].append(cpu_s() - c0)
    ratio = float(np.median(times["gradient"]) / np.median(times["forward"]))
    return {"points": n, "cpu_s": times, "ratio": ratio, "loadavg": harness.loadavg()}


def run_method(
    method: str,
    seeds: int,
    budget: int,
    c: float,
    starts: int,
    tiny: bool,
    duration: float,
    kind: str = "wall",
) -> dict:
    """Returns every seed's best ISE and values for ``method`` at ``budget`` forward-equivalent
    evaluations (``c`` per gradient step), with its compile, run wall and run CPU seconds."""
    import jax
    import jax.numpy as jnp

    import jaxforce as jf
    from jaxforce import refine
    from jaxforce import space as space_module

    task, sp, swarm, one, base, lower, upper = problem(tiny, duration, kind)
    keys = jax.vmap(jax.random.key)(jnp.arange(seeds) + 100)
    d = len(sp.names)
    grad_steps = lambda b: max(1, int(b // c))  # noqa: E731
    if method in ("pso", "pso+refine"):
        pso_budget = budget if method == "pso" else budget // 2
        iters = max(1, pso_budget // PSO_PARTICLES - 1)
        steps = 0 if method == "pso" else grad_steps(budget - PSO_PARTICLES * (iters + 1))

        def fn(keys):
            r = jax.vmap(lambda k: jf.tune(task, k, PSO_PARTICLES, iters, space=sp, refine_steps=steps))(keys)
            return r.fitness, r.params

        config = {"particles": PSO_PARTICLES, "iters": iters, "refine_steps": steps}
        used = PSO_PARTICLES * (iters + 1) + c * (steps + 1 if steps else 0)
    elif method == "multistart-adam":
        steps = max(1, grad_steps(budget / starts) - 1)
        lo_u, hi_u = sp.search_box(jnp.float32)

        def fn(keys):
            def one_seed(k):
                u = jax.random.uniform(k, (starts, d), jnp.float32, lo_u, hi_u)
                x0 = space_module.to_values(u, sp.structure, lower, upper)
                r = jax.vmap(
                    lambda x: refine.refine(
                        one,
                        x,
                        lower,
                        upper,
                        args=(task, base),
                        steps=steps,
                        learning_rate=LEARNING_RATE,
                        scales=sp.scales,
                    )
                )(x0)
                i = jnp.argmin(r.loss_after)
                return r.loss_after[i], r.x[i]

            return jax.vmap(one_seed)(keys)

        config = {"starts": starts, "steps": steps, "learning_rate": LEARNING_RATE}
        used = starts * (steps + 1) * c
    else:
        from evosax import algorithms

        gens = max(1, budget // CMA_POP)
        es = algorithms.CMA_ES(population_size=CMA_POP, solution=jnp.zeros(d))
        params = es.default_params.replace(std_init=jnp.asarray(0.3))
        lo_u, hi_u = sp.search_box(jnp.float32)

        def fn(keys):
            def one_seed(k):
                k0, k1 = jax.random.split(k)
                state = es.init(k0, jnp.full(d, 0.5), params)

                def gen(carry, k):
                    state, best, best_x = carry
                    ka, kt = jax.random.split(k)
                    x, state = es.ask(ka, state, params)
                    u = lo_u + jnp.clip(x, 0.0, 1.0) * (hi_u - lo_u)
                    f = swarm(u, task, base, lower, upper)
                    f = jnp.where(jnp.isfinite(f), f, jnp.inf)
                    state, _ = es.tell(kt, x, jnp.where(jnp.isfinite(f), f, 1e12), state, params)
                    i = jnp.argmin(f)
                    better = f[i] < best
                    return (state, jnp.where(better, f[i], best), jnp.where(better, u[i], best_x)), None

                carry0 = (state, jnp.asarray(jnp.inf, jnp.float32), jnp.zeros(d, jnp.float32))
                (_, best, best_u), _ = jax.lax.scan(gen, carry0, jax.random.split(k1, gens))
                return best, space_module.to_values(best_u, sp.structure, lower, upper)

            return jax.vmap(one_seed)(keys)

        config = {"population": CMA_POP, "generations": gens, "std_init": 0.3}
        used = CMA_POP * gens
    (best, x), compile_cpu, wall, cpu = timed(fn, keys)
    return {
        "method": method,
        "config": config,
        "budget_used": float(used),
        "best": best.tolist(),
        "values": x.tolist(),
        "compile_cpu_s": round(compile_cpu, 1),
        "run_wall_s": round(wall, 1),
        "run_cpu_s": round(cpu, 1),
        "loadavg": harness.loadavg(),
    }


def summary(record: dict) -> dict:
    """Returns {method: (median, q25, q75, min, max) of best / best known, within 1 %}."""
    runs = [r for r in record["runs"].values()]
    best_known = min(min(b for b in r["best"] if np.isfinite(b)) for r in runs)
    out = {}
    for r in runs:
        ratio = np.asarray(r["best"], float) / best_known
        q25, med, q75 = np.percentile(ratio, [25, 50, 75])
        out[r["method"]] = (med, q25, q75, ratio.min(), ratio.max(), int(np.sum(ratio <= 1.01)))
    return {"best_known": best_known, "methods": out}


def markdown(record: dict, current: bool = True) -> str:
    """Returns RESULTS.md's table of the record; its CPU seconds only when ``current`` (the record
    measured today's ``jaxforce/``), the budgets and ratios always."""
    s = summary(record)
    n = record["seeds"]
    sliding = record.get("task") == "sliding"
    what = 'objective "sliding"' if sliding else "ISE"
    lines = [
        harness.heading(
            record, f"{len(record['space'])}-D tuners at {record['budget']} forward-equivalent evaluations"
        ),
        "",
        f"| method | configuration | best {what} / best known: median [IQR] (min–max) | within 1 % "
        "| run CPU s (all seeds) | CPU / pso's | budget used |",
        "|---|---|---|---:|---:|---:|---:|",
    ]
    if not current:
        lines[0] += "\n\n" + harness.stale_note(record)
    for m in record["methods"]:
        if m not in record["runs"]:
            lines.append(f"| {m} | not run ({PEERS.get(m, '?')} missing) | - | - | - | - | - |")
            continue
        r = record["runs"][m]
        med, q25, q75, lo, hi, within = s["methods"][m]
        cfg = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in r["config"].items())
        cpu = f"{r['run_cpu_s']:.0f}" if current else "-"
        rel = r["run_cpu_s"] / record["runs"]["pso"]["run_cpu_s"] if "pso" in record["runs"] else float("nan")
        lines.append(
            f"| {m} | {cfg} | {med:.3f} [{q25:.3f}, {q75:.3f}] ({lo:.3f}–{hi:.3f}) | {within}/{n} "
            f"| {cpu} | {rel:.2f} | {r['budget_used']:.0f} |"
        )
    cal = record["calibration"]
    lines.append("")
    lines.append(
        f"Best known {what} {s['best_known']:.4g} N² s (the lowest of every run above); {n} seeds; "
        f"a gradient step counted as c = {cal['ratio']:.2f} closed loops (CPU-second ratio measured "
        f"first, {cal['points']} points); T = {record['duration']:g} s, "
        + (
            "the sliding task (friction µ = 0.3, a 50 mm line, the 6-D admittance; the space: "
            + ", ".join(e[0] for e in record["space"])
            + "). "
            if sliding
            else f"k_env = {record['k_env']:g} N/m. "
        )
        + f"Load average {record['loadavg_start']} at the start."
    )
    if record.get("reduced"):
        lines.append("")
        lines.append(f"A reduced configuration; the full one: `{record['full_command']}`.")
    return "\n".join(lines) + "\n"


def figure(record: dict, path: Path) -> Path:
    """Writes the per-seed best / best known of each method (a strip plot, log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = summary(record)
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    names = [m for m in record["methods"] if m in record["runs"]]
    for i, m in enumerate(names):
        ratio = np.asarray(record["runs"][m]["best"], float) / s["best_known"]
        ax.plot(np.full(len(ratio), i) + np.linspace(-0.15, 0.15, len(ratio)), ratio, "o", ms=5)
        ax.plot([i - 0.3, i + 0.3], [np.median(ratio)] * 2, "k-", lw=2)
    ax.set_xticks(range(len(names)), names)
    ax.set(
        yscale="log",
        ylabel="best ISE / best known",
        title=f"{len(record['space'])}-D space, {record.get('task', 'wall')} task, budget {record['budget']} "
        "(median: bar)",
    )
    ax.grid(alpha=0.3, which="both", axis="y")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


FULL = ["--seeds", "10", "--budget", "1600", "--starts", "8", "--duration", "1.0"]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--budget", type=int, default=1600, help="forward-equivalent evaluations per run")
    ap.add_argument("--starts", type=int, default=8, help="multi-start Adam: starts per run")
    ap.add_argument("--duration", type=float, default=1.0, help="horizon T, s")
    ap.add_argument("--tiny", action="store_true", help="2 seeds, budget 80, T = 0.4 s: a smoke test")
    ap.add_argument("--task", choices=TASKS, default="wall", help="the stiff wall or the sliding task")
    ap.add_argument("--out", type=Path, default=None, help="default: highdim.json, highdim_sliding.json")
    args = ap.parse_args(argv)
    for name in ("seeds", "budget", "starts"):
        if getattr(args, name) < 1:
            print(f"tuners_highdim: --{name} must be >= 1", file=sys.stderr)
            return 2
    if args.out is None:
        args.out = OUT_SLIDING if args.task == "sliding" else OUT
    if args.task == "sliding" and "--duration" not in argv:
        args.duration = SLIDING_DURATION
    if args.tiny:
        args.seeds, args.budget, args.starts = 2, 80, 2
        args.duration = 0.4 if args.task == "wall" else args.duration
    methods = [m for m in args.methods if available(m)]
    for m in args.methods:
        if m not in methods:
            print(f"skipping {m}: {PEERS[m]} is not installed (pip install -e '.[peers]')", file=sys.stderr)
    record = harness.new_record(
        "tuners_highdim.py",
        argv,
        k_env=K_ENV,
        duration=args.duration,
        task=args.task,
        space=[list(e) for e in space_entries(args.tiny, args.task)],
        methods=list(args.methods),
        seeds=args.seeds,
        budget=args.budget,
        starts=args.starts,
        tiny=args.tiny,
        reduced=[args.seeds, args.budget, args.starts] != [10, 1600, 8] or args.tiny,
        xla_flags=os.environ.get("XLA_FLAGS"),
        full_command="python benchmarks/tuners_highdim.py "
        + " ".join(FULL if args.task == "wall" else FULL[:-2] + ["--task", "sliding"]),
    )
    with harness.cases(args.out, "tuners_highdim.py", argv) as case:
        record["calibration"] = case("calibration", lambda: calibration(args.tiny, args.duration, args.task))
        c = record["calibration"]["ratio"]
        record["runs"] = {}
        for m in methods:
            record["runs"][m] = case(
                m,
                lambda m=m: run_method(
                    m, args.seeds, args.budget, c, args.starts, args.tiny, args.duration, args.task
                ),
            )
            print(f"{m}: done", file=sys.stderr, flush=True)
    harness.write_record(record, args.out, markdown(record))
    figure(record, args.out.with_suffix(".png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
