"""Best ISE against evaluations for jaxforce's PSO and its peers, on the paper's task.

Every optimiser searches the same box, log10 of [0.1, 1000]³ (the paper variant: the linear box,
as ``tune`` runs it), with the same population per generation and the same number of
generations, so the x axis — closed-loop evaluations — is an equal budget for all:

- ``jaxforce-standard`` / ``jaxforce-paper``: ``jaxforce.pso`` (``pso.init`` / ``pso.step``,
  what ``tune`` scans), iters = generations − 1;
- ``random``: log-uniform draws in the box;
- ``evosax-pso``, ``evosax-cmaes``: evosax's ``PSO`` and ``CMA_ES`` with their default
  parameters (CMA-ES from the box centre, σ₀ = 1 decade), candidates clipped to the box;
- ``pycma``: the ``cma`` package's ``CMAEvolutionStrategy`` (σ₀ = 1 decade, its box bounds).

At each stiffness all runs — methods × seeds — advance in lockstep: each generation, every run's
candidates go through ONE jitted ``jax.vmap`` of the closed loop (the JAX optimisers' own
ask/tell steps are ``jax.vmap``-ed over runs). evosax and cma are the ``[peers]`` extra
(``pip install -e ".[peers]"``); a method whose package is missing is skipped and listed as such.

The record (``--out``, default ``benchmarks/results/tuners/tuners.json``) holds every run's
best-so-far curve; ``markdown`` and ``figure`` render the table and the figure of
``benchmarks/RESULTS.md`` from it, against the best known ISE (``tests/data/best_ise.json``).

An interrupted run (Ctrl-C: exit 130; a killed job) resumes from the stiffnesses it finished when
started again with the same command (``harness.cases``).

    nice -n 19 python benchmarks/tuners.py                       # the record (minutes)
    python benchmarks/tuners.py --tiny --out /tmp/tuners.json    # a smoke test (the test)
    python benchmarks/tuners.py --figure benchmarks/results/tuners/tuners.json   # redraw tuners.png
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxforce as jf  # noqa: E402
from benchmarks import harness  # noqa: E402
from jaxforce import pso  # noqa: E402
from jaxforce.experiments import store  # noqa: E402
from jaxforce.tune import LOWER, UPPER, swarm_ise  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "tuners" / "tuners.json"
FIGURE = ROOT / "benchmarks" / "results" / "tuners" / "tuners.png"
BEST_JSON = ROOT / "tests" / "data" / "best_ise.json"
METHODS = ("jaxforce-standard", "jaxforce-paper", "random", "evosax-pso", "evosax-cmaes", "pycma")
PEERS = {"evosax-pso": "evosax", "evosax-cmaes": "evosax", "pycma": "cma"}
LO_U, HI_U = np.log10(LOWER), np.log10(UPPER)  # the search box, log10 units
SIGMA0 = 1.0  # CMA-ES initial step: one decade


def available(method: str) -> bool:
    """Returns whether the package ``method`` needs is importable."""
    return method not in PEERS or importlib.util.find_spec(PEERS[method]) is not None


# ---------------------------------------------------------------------------------------------
# Optimisers as ask/tell over a batch of runs: ask(state) -> (state, params (runs, pop, 3)),
# tell(state, params, fitness (runs, pop)) -> state. Params are in parameter space (SI).


class JaxforcePSO:
    """``jaxforce.pso`` as ask/tell: ``pso.step`` is deterministic in its state, so asking runs it
    with a dummy fitness to read the positions, and telling runs it again with the real fitness."""

    def __init__(self, variant: str, pop: int, generations: int):
        self.config = pso.standard_config() if variant == "standard" else pso.paper_config()
        self.log_space = variant == "standard"
        self.pop, self.iters = pop, generations - 1
        self.lower, self.upper = jnp.asarray(LOWER), jnp.asarray(UPPER)
        # run op by op (a few ms per generation): no compile of its own, so the tiny mode stays cheap
        self._ask = jax.vmap(self._ask_one)
        self._tell = jax.vmap(self._tell_one)

    def init(self, keys: jax.Array):
        return jax.vmap(lambda k: pso.init(k, self.lower, self.upper, self.pop, log_space=self.log_space))(
            keys
        )

    def _step(self, state, fitness_fn, args):
        return pso.step(
            state,
            fitness_fn,
            args,
            self.config,
            lower=self.lower,
            upper=self.upper,
            iters=self.iters,
            log_space=self.log_space,
        )

    def _ask_one(self, state):
        seen = []

        def record(params):
            seen.append(params)
            return jnp.zeros(params.shape[0], params.dtype)

        self._step(state, record, ())
        return seen[0]

    def _tell_one(self, state, fitness):
        return self._step(state, lambda params, f: f, (fitness,))

    def ask(self, state):
        return state, self._ask(state)

    def tell(self, state, params, fitness):
        return self._tell(state, jnp.asarray(fitness))


class RandomSearch:
    """Log-uniform draws in the box, a fresh population per generation."""

    def __init__(self, pop: int):
        self.pop = pop
        self._draw = jax.vmap(self._draw_one)

    def init(self, keys: jax.Array):
        return keys

    def _draw_one(self, key):
        key, sub = jax.random.split(key)
        u = jax.random.uniform(sub, (self.pop, 3), minval=jnp.asarray(LO_U), maxval=jnp.asarray(HI_U))
        return key, 10.0**u

    def ask(self, state):
        return self._draw(state)

    def tell(self, state, params, fitness):
        return state


class Evosax:
    """evosax ``PSO`` or ``CMA_ES`` in log10 space, vmapped over runs; candidates clipped to the box
    for evaluation (the clipped point's fitness is told for the candidate)."""

    def __init__(self, name: str, pop: int):
        from evosax import algorithms

        self.name, self.pop = name, pop
        dummy = jnp.zeros(3)
        self.es = (algorithms.PSO if name == "pso" else algorithms.CMA_ES)(
            population_size=pop, solution=dummy
        )
        params = self.es.default_params
        if name == "cmaes":
            params = params.replace(std_init=jnp.asarray(SIGMA0))
        self.params = params
        self._ask = jax.jit(jax.vmap(self._ask_one))
        self._tell = jax.jit(jax.vmap(self._tell_one))
        self._init_pso = jax.jit(jax.vmap(self._init_pso_one))

    def init(self, keys: jax.Array):
        # (keys, evosax state or None before PSO's first evaluated population, last candidates)
        if self.name == "cmaes":
            mean = jnp.full(3, 0.5 * (LO_U[0] + HI_U[0]))
            return keys, jax.vmap(lambda k: self.es.init(k, mean, self.params))(keys), None
        return keys, None, None

    def _ask_one(self, key, state):
        key, sub = jax.random.split(key)
        x, state = self.es.ask(sub, state, self.params)
        return key, state, x

    def _tell_one(self, key, x, fitness, state):
        key, sub = jax.random.split(key)
        state, _ = self.es.tell(sub, x, fitness, state, self.params)
        return key, state

    def _first_one(self, key):
        key, sub = jax.random.split(key)
        return key, jax.random.uniform(sub, (self.pop, 3), minval=LO_U[0], maxval=HI_U[0])

    def _init_pso_one(self, key, x, fitness):
        key, sub = jax.random.split(key)
        return key, self.es.init(sub, x, fitness, self.params)

    def ask(self, state):
        keys, es_state, _ = state
        if es_state is None:  # evosax's PSO starts from an evaluated population: drawn uniformly
            keys, x = jax.vmap(self._first_one)(keys)
        else:
            keys, es_state, x = self._ask(keys, es_state)
        return (keys, es_state, x), 10.0 ** jnp.clip(x, LO_U[0], HI_U[0])

    def tell(self, state, params, fitness):
        keys, es_state, x = state
        fitness = jnp.asarray(fitness)
        if es_state is None:
            keys, es_state = self._init_pso(keys, x, fitness)
        else:
            keys, es_state = self._tell(keys, x, fitness, es_state)
        return keys, es_state, None


class PyCMA:
    """pycma's ``CMAEvolutionStrategy``, one per run, in log10 space with its own box handling."""

    def __init__(self, pop: int):
        import cma

        self.cma, self.pop = cma, pop

    def init(self, seeds: list[int]):
        centre = 0.5 * (LO_U[0] + HI_U[0])
        opts = {"popsize": self.pop, "bounds": [list(LO_U), list(HI_U)], "verbose": -9, "seed": 0}
        return [self.cma.CMAEvolutionStrategy([centre] * 3, SIGMA0, dict(opts, seed=s + 1)) for s in seeds]

    def ask(self, state):
        xs = [np.asarray(es.ask()) for es in state]
        return (state, xs), 10.0 ** np.clip(np.stack(xs), LO_U, HI_U)

    def tell(self, state, params, fitness):
        runs, xs = state
        f = np.asarray(fitness, dtype=float)
        f = np.where(np.isfinite(f), f, 1e12)  # cma ranks the candidates; +inf is kept out of its means
        for es, x, fi in zip(runs, xs, f):
            es.tell(list(x), list(fi))
        return runs


def make(method: str, pop: int, generations: int):
    """Returns the ask/tell optimiser named ``method``."""
    if method.startswith("jaxforce-"):
        return JaxforcePSO(method.split("-", 1)[1], pop, generations)
    if method == "random":
        return RandomSearch(pop)
    if method.startswith("evosax-"):
        return Evosax(method.split("-", 1)[1], pop)
    return PyCMA(pop)


# ---------------------------------------------------------------------------------------------
# the run


def run(
    methods: list[str],
    k_envs: list[float],
    seeds: int,
    pop: int,
    generations: int,
    duration: float,
    case: Callable[[str, Callable[[], Any]], Any] | None = None,
) -> dict:
    """Returns {method: {k_env: (seeds, generations) best-so-far ISE}}: per k_env, every method's
    runs in lockstep (``run_k_env``), each k_env a unit of work of ``case`` (``harness.cases``)
    when given. Every run (method, k_env, seed) has its own key, so the split changes no value."""
    case = case or (lambda name, measure: measure())
    out: dict = {m: {} for m in methods}
    for k in k_envs:
        one = case(f"k_env-{k:g}", lambda k=k: run_k_env(methods, k, seeds, pop, generations, duration))
        for m in methods:
            out[m][f"{k:g}"] = one[m]
    return out


def run_k_env(methods: list[str], k: float, seeds: int, pop: int, generations: int, duration: float) -> dict:
    """Returns {method: (seeds, generations) best-so-far ISE} at k_env = ``k``, all runs of all
    methods in lockstep: one evaluation of the closed loop per generation."""
    k_envs = [k]
    task = jf.Task(duration=duration)
    evaluate = jax.jit(swarm_ise)
    runs = [(k, s) for k in k_envs for s in range(seeds)]
    opts, states = {}, {}
    for m in methods:
        opts[m] = make(m, pop, generations)
        if m == "pycma":
            states[m] = opts[m].init([s for _, s in runs])
        else:
            # one fold_in stream per method, then per (k_env, seed) run: common seeds across k_env
            keys = jnp.stack([jax.random.fold_in(jax.random.key(s), METHODS.index(m)) for _, s in runs])
            states[m] = opts[m].init(keys)
    best = {m: np.full((len(runs), generations), np.inf) for m in methods}
    for g in range(generations):
        asked = {}
        for m in methods:
            states[m], params = opts[m].ask(states[m])
            asked[m] = np.asarray(params, dtype=np.float32)
        fitness = {m: np.empty((len(runs), pop)) for m in methods}
        batch = np.concatenate([asked[m] for m in methods], axis=1)  # (runs, methods × pop, 3)
        for k in k_envs:
            rows = [j for j, (kk, _) in enumerate(runs) if kk == k]
            f = np.asarray(evaluate(jnp.asarray(batch[rows].reshape(-1, 3)), task.replace(k_env=k)))
            f = f.reshape(len(rows), len(methods), pop)
            for mi, m in enumerate(methods):
                fitness[m][rows] = f[:, mi]
        for m in methods:
            states[m] = opts[m].tell(states[m], asked[m], fitness[m])
            prev = best[m][:, g - 1] if g else np.full(len(runs), np.inf)
            best[m][:, g] = np.minimum(
                prev, np.min(np.where(np.isfinite(fitness[m]), fitness[m], np.inf), axis=1)
            )
        print(f"k_env {k:g}: generation {g + 1}/{generations}", file=sys.stderr, flush=True)
    return {m: best[m].tolist() for m in methods}


def curves(record: dict, best_known: dict[str, float]) -> dict:
    """Returns {method: {k_env: (median, q25, q75, within 1 %) per generation}} of best / best known."""
    out: dict = {}
    for m, per_k in record["curves"].items():
        out[m] = {}
        for k, runs in per_k.items():
            ratio = np.asarray(runs) / best_known[k]
            q25, med, q75 = np.percentile(ratio, [25, 50, 75], axis=0)
            out[m][k] = (med, q25, q75, np.sum(ratio <= 1.01, axis=0))
    return out


def best_known_of(path: Path = BEST_JSON) -> dict[str, float]:
    """Returns {k_env label: best known ISE} (``tests/data/best_ise.json``)."""
    rec = json.loads(path.read_text(encoding="utf-8"))
    return {f"{k:g}": float(v) for k, v in zip(rec["k_env"], rec["best_ise"])}


def markdown(record: dict, best_known: dict[str, float]) -> str:
    """Returns the table: median [IQR] of best ISE / best known, and runs within 1 %, at three budgets."""
    c = curves(record, best_known)
    gens, pop = record["generations"], record["population"]
    cols = sorted({max(1, gens // 4) - 1, max(1, gens // 2) - 1, gens - 1})
    head = "| method | k_env (N/m) | " + " | ".join(f"{(g + 1) * pop} evaluations" for g in cols) + " |"
    lines = [head, "|---|---:|" + "---|" * len(cols)]
    n = record["seeds"]
    for m in record["methods"]:
        if m not in c:
            lines.append(f"| {m} | - | " + " | ".join("not run" for _ in cols) + " |")
            continue
        for k in sorted(c[m], key=float):
            med, q25, q75, within = c[m][k]
            cells = [f"{med[g]:.3f} [{q25[g]:.3f}, {q75[g]:.3f}], {int(within[g])}/{n}" for g in cols]
            lines.append(f"| {m} | {k} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def readme_block(record: dict, best_known: dict[str, float]) -> str:
    """Returns the README table: per method and k_env, runs within 1 % of the best known ISE and the
    median best / best known, at the full budget."""
    c = curves(record, best_known)
    ks = sorted({k for per_k in c.values() for k in per_k}, key=float)
    n, g = record["seeds"], record["generations"]
    head = "| optimiser | " + " | ".join(f"{k} N/m: within 1 % / median ratio" for k in ks) + " |"
    lines = [head, "|---|" + "---|" * len(ks)]
    for m in record["methods"]:
        if m not in c:
            lines.append(f"| {m} | " + " | ".join("not run" for _ in ks) + " |")
            continue
        cells = [f"{int(c[m][k][3][g - 1])}/{n} / {c[m][k][0][g - 1]:.3f}" for k in ks]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append(
        f"{record['population']} candidates × {g} generations = {record['population'] * g} closed-loop "
        f"evaluations per run, {n} seeds, T = {record['duration']:g} s (`benchmarks/tuners.py`, record "
        "`benchmarks/results/tuners/tuners.json`)."
    )
    return "\n".join(lines) + "\n"


def figure(record: dict, best_known: dict[str, float], path: Path = FIGURE) -> Path:
    """Writes the best-ISE-vs-evaluations figure (median line, IQR band, per method and k_env)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = curves(record, best_known)
    ks = sorted({k for per_k in c.values() for k in per_k}, key=float)
    fig, axes = plt.subplots(1, len(ks), figsize=(5.5 * len(ks), 4.2), squeeze=False)
    evals = np.arange(1, record["generations"] + 1) * record["population"]
    for ax, k in zip(axes[0], ks):
        for m in c:
            med, q25, q75, _ = c[m][k]
            (line,) = ax.plot(evals, med, label=m)
            ax.fill_between(evals, q25, q75, color=line.get_color(), alpha=0.15)
        ax.set(
            yscale="log",
            xlabel="closed-loop evaluations",
            ylabel="best ISE / best known",
            title=f"k_env = {k} N/m ({record['seeds']} seeds: median, IQR)",
        )
        ax.axhline(1.01, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--k-envs", nargs="+", type=float, default=[500.0, 5000.0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--population", type=int, default=10)
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--duration", type=float, default=2.0, help="horizon T, s (the paper: 2)")
    ap.add_argument("--tiny", action="store_true", help="2 seeds, 4 × 2, T = 0.3 s: a smoke test")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--figure", type=Path, metavar="RECORD", help="only draw the figure of RECORD (next to it)"
    )
    args = ap.parse_args(argv)
    if args.figure:
        figure(json.loads(args.figure.read_text()), best_known_of(), args.figure.with_suffix(".png"))
        return 0
    if args.tiny:
        args.seeds, args.population, args.generations, args.duration = 2, 4, 2, 0.3
    methods = [m for m in args.methods if available(m)]
    skipped = [m for m in args.methods if m not in methods]
    for m in skipped:
        print(f"skipping {m}: {PEERS[m]} is not installed (pip install -e '.[peers]')", file=sys.stderr)
    t0 = time.perf_counter()
    load0 = list(os.getloadavg())
    record = {
        "command": "python benchmarks/tuners.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "jax": jax.__version__,
        "methods": list(args.methods),
        "skipped": skipped,
        "k_envs": args.k_envs,
        "seeds": args.seeds,
        "population": args.population,
        "generations": args.generations,
        "duration": args.duration,
    }
    # Each k_env is a unit of work that an interrupted run resumes from (harness.cases).
    with harness.cases(args.out, "tuners.py", list(argv if argv is not None else sys.argv[1:])) as case:
        record["curves"] = run(
            methods, args.k_envs, args.seeds, args.population, args.generations, args.duration, case
        )
        record["wall_s"] = round(time.perf_counter() - t0, 1)
        record["loadavg"] = [load0, list(os.getloadavg())]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        store.write_atomic(args.out, json.dumps(record, indent=1) + "\n")
    figure(record, best_known_of(), args.out.with_suffix(".png"))
    print(f"wrote {args.out} and its figure ({record['wall_s']} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
