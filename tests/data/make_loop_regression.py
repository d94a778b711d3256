"""Writes loop_regression.json: ISE of the closed loop (float64) pinned before the loop was split
into stages. Regression values (the implementation's own output), not an independent truth: the
stage refactor must reproduce them to 1e-12. Run from the repo root:
``python tests/data/make_loop_regression.py`` (``--check`` compares instead of writing)."""

import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import jaxforce as jf  # noqa: E402
from jaxforce.adapt import GainSchedule  # noqa: E402

PARAMS = [[1.0, 60.0, 10.0], [0.1, 13.0, 0.8], [0.5, 30.0, 50.0]]


def variants():
    short = dict(duration=0.5)
    sched = GainSchedule(
        jnp.array([250.0, 500.0, 2000.0]), jnp.array([[0.1, 7.0, 0.2], [0.1, 13.0, 0.8], [0.1, 37.0, 30.0]])
    )
    return {
        "paper": {},
        "rk4": dict(short, integrator="rk4"),
        "full_ff": dict(short, feedforward="full"),
        "no_ff": dict(short, feedforward="none"),
        "ik3": dict(short, ik_iters=3),
        "damped_wall": dict(short, b_env=5.0, k_env=1000.0),
        "payload_friction_plant": dict(short, plant=jf.with_payload(jf.puma560(friction=True), 1.0)),
        "switch": dict(duration=0.6, switch_time=0.3, k_env_after=2000.0, x_wall_after=0.601),
        "delay_noise": dict(short, sensor_delay=2, force_noise_std=0.5, noise_key=jax.random.key(3)),
        "schedule": dict(duration=0.6, switch_time=0.3, k_env_after=2000.0, schedule=sched),
    }


def main() -> None:
    import sys

    path = Path(__file__).with_name("loop_regression.json")
    if "--check" in sys.argv:  # compare the current loop with the pinned values
        pinned = json.loads(path.read_text())["ise"]
        for name, options in variants().items():
            task = jf.Task(**options)
            ise = jax.vmap(jf.ise, (0, None))(jnp.array(PARAMS), task)
            rel = max(abs(a - b) / abs(b) for a, b in zip(map(float, ise), pinned[name]))
            print(f"{name}: max relative difference {rel:.2e}", flush=True)
        return
    out = {}
    for name, options in variants().items():
        task = jf.Task(**options)
        ise = jax.vmap(jf.ise, (0, None))(jnp.array(PARAMS), task)
        out[name] = [float(v) for v in ise]
        print(name, out[name])
    path.write_text(json.dumps({"params": PARAMS, "ise": out}, indent=1) + "\n")


if __name__ == "__main__":
    main()
