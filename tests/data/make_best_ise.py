"""Writes best_ise.json: the best ISE known for the paper's task (T = 2 s, float32) at every
k_env of the sweep, found with a budget far beyond ``tune``'s: standard PSO in log space,
RESTARTS independent swarms of PARTICLES × ITERS per stiffness (one vmapped call over restarts
and stiffnesses), then Adam refinement (forward-mode gradients, ``refine``) of every restart's
best, then a finer refinement of the best per stiffness. The reference the tuner study
(``benchmarks/tune_study.py``) measures ``tune`` against. Run from the repository root:
``nice -n 19 python tests/data/make_best_ise.py`` (minutes on 2 cores).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxforce as jf  # noqa: E402
from jaxforce import refine  # noqa: E402
from jaxforce.simulate import _ise  # noqa: E402
from jaxforce.tune import LOWER, UPPER  # noqa: E402

K_ENVS = (250.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0)
RESTARTS, PARTICLES, ITERS = 4, 24, 20
REFINE = ((25, 0.05), (50, 0.01))  # (steps, Adam learning rate): every restart's best, then the best
SEED = 12345  # a stream apart from the seeds of the study (0..9)
PATH = Path(__file__).with_name("best_ise.json")


def _refine_all(x0: jax.Array, k_envs: jax.Array, task: jf.Task, steps: int, lr: float):
    def one(x, k):
        return refine.refine(
            _ise,
            x,
            jnp.asarray(LOWER),
            jnp.asarray(UPPER),
            args=(task.replace(k_env=k),),
            steps=steps,
            learning_rate=lr,
        )

    return jax.jit(jax.vmap(one))(x0, k_envs)


def main() -> None:
    t0 = time.perf_counter()
    task = jf.Task()
    k_envs = jnp.asarray(K_ENVS)
    keys = jax.random.split(jax.random.key(SEED), RESTARTS)
    grid = jax.jit(jax.vmap(lambda key: jf.tune_sweep(task, k_envs, key, PARTICLES, ITERS, refine_steps=0)))
    pso = grid(keys)  # (restarts, k)
    pso_ise = np.asarray(pso.fitness)
    print(f"PSO done {time.perf_counter() - t0:.0f} s: {pso_ise.min(axis=0)}", file=sys.stderr, flush=True)
    steps1, lr1 = REFINE[0]
    x = pso.params.reshape(-1, 3)
    k_rep = jnp.tile(k_envs, RESTARTS)
    r1 = _refine_all(x, k_rep, task, steps1, lr1)
    ise1 = np.asarray(r1.loss_after).reshape(RESTARTS, len(K_ENVS))
    x1 = np.asarray(r1.x).reshape(RESTARTS, len(K_ENVS), 3)
    best = ise1.argmin(axis=0)
    print(f"refine 1 done {time.perf_counter() - t0:.0f} s: {ise1.min(axis=0)}", file=sys.stderr, flush=True)
    steps2, lr2 = REFINE[1]
    x_best = jnp.asarray(x1[best, np.arange(len(K_ENVS))])
    r2 = _refine_all(x_best, k_envs, task, steps2, lr2)
    ise2, x2 = np.asarray(r2.loss_after), np.asarray(r2.x)
    check = np.asarray(jax.jit(jax.vmap(lambda x, k: _ise(x, task.replace(k_env=k))))(r2.x, k_envs))
    record = {
        "command": "python tests/data/make_best_ise.py",
        "task": "paper task, T = 2 s, dt = 1 ms, float32",
        "budget": {
            "restarts": RESTARTS,
            "particles": PARTICLES,
            "iters": ITERS,
            "refine": [list(r) for r in REFINE],
            "seed": SEED,
        },
        "wall_s": round(time.perf_counter() - t0, 1),
        "jax": jax.__version__,
        "k_env": list(K_ENVS),
        "best_ise": [float(v) for v in check],
        "best_params": [[float(v) for v in p] for p in x2],
        "pso_best_ise": [float(v) for v in pso_ise.min(axis=0)],
        "pso_restart_ise": pso_ise.T.tolist(),
        "refined_restart_ise": ise1.T.tolist(),
        "final_refine_ise": [float(v) for v in ise2],
    }
    PATH.write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps({k: record[k] for k in ("best_ise", "best_params", "wall_s")}), flush=True)


if __name__ == "__main__":
    main()
