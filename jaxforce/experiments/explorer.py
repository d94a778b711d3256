"""A live view of the force response for notebooks: sliders for (m, b, k), k_env and f_d.

``Explorer(task)`` holds a matplotlib figure of the contact force and its reference;
``update(m, b, k, k_env, f_desired)`` simulates the closed loop and redraws the lines. The
impedance, k_env and f_d are leaves of the compiled loop, so after the first call a move costs
one run of the loop and a redraw, never a compilation. ``sliders(explorer)`` binds ipywidgets
sliders to it (the optional ``[notebook]`` extra: ``pip install "jaxforce[notebook]"``)::

    from jaxforce.experiments.explorer import Explorer, sliders
    sliders(Explorer(jf.Task()))
"""

from __future__ import annotations

from typing import Any, NamedTuple, cast

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from jaxforce import loop
from jaxforce._checks import check_params
from jaxforce.experiments.figures import params_label
from jaxforce.simulate import Trajectory, in_run_dtype, metrics
from jaxforce.task import Task, check_dtype
from jaxforce.tune import LOWER, UPPER

START = (1.0, 60.0, 10.0)  # (m, b, k): kg, N s/m, N/m — a heavy, stiff, hand-picked impedance
K_ENV_RANGE = (100.0, 20000.0)  # N/m, the sliders' range (the sweep's 250 ... 10000 and beyond)
F_DESIRED_RANGE = (5.0, 60.0)  # N


# XLA CPU's thunk executor runs a loop body's kernels one after another on the calling thread only
# when every buffer of the body is at most this many bytes; a scan that stacks a whole horizon's
# records into (n_steps,) buffers misses that and schedules every kernel of every step on its
# thread pool: ``jf.simulate``'s 2,000 steps take about three times ``jf.ise``'s CPU time and more
# in wall time (``loop.scan_steps``). ``_response`` therefore scans chunks of steps whose records
# stay under it, inside a scan over the chunks: the chunk is the largest divisor of the horizon's
# steps that fits (one copy of the step in the program; a horizon of a prime number of steps
# gets chunks of one step, as slow as ``simulate``).
SEQUENTIAL_BYTES = 512


def chunk_steps(n_steps: int, itemsize: int) -> int:
    """Returns the steps per chunk of ``_response``: the largest divisor of ``n_steps`` whose
    records of ``itemsize`` bytes fit in ``SEQUENTIAL_BYTES``."""
    limit = max(1, SEQUENTIAL_BYTES // itemsize)
    return max(d for d in range(1, min(n_steps, limit) + 1) if n_steps % d == 0)


class Response(NamedTuple):
    """What the figure and ``metrics`` need of a run (the fields of ``simulate.Trajectory`` that
    ``metrics`` reads, with ``simulate``'s values bit for bit)."""

    t: jax.Array  # (n,) time, s
    x: jax.Array  # (n,) tool coordinate along the wall normal, m
    f: jax.Array  # (n,) contact force, N
    f_ref: jax.Array  # (n,) filtered force reference f_r, N
    f_desired: jax.Array  # () f_d, N
    failed: jax.Array  # () bool


def _records(task: Task, consts: loop.Consts, carry: tuple, length: int) -> tuple[tuple, tuple]:
    def body(c: tuple, _: None) -> tuple[tuple, tuple]:
        state, k = c
        state, rec = loop.step(task, consts, state, k)
        return (state, k + 1), (rec.t, rec.x, rec.f, rec.f_ref)

    return jax.lax.scan(body, carry, None, length=length)


@jax.jit
def _response(params: jax.Array, task: Task) -> Response:
    """``simulate``'s rollout (``in_run_dtype``, ``loop.prepare``, ``loop.init``, the steps with
    the index in the carry: ``loop.scan_steps``), its records stacked a chunk at a time."""
    params, task = in_run_dtype(params, task)
    consts = loop.prepare(params, task)
    carry = (loop.batched_like(loop.init(params, task, consts), params), jnp.zeros((), params.dtype))
    chunk = chunk_steps(task.n_steps, params.dtype.itemsize)
    carry, recs = jax.lax.scan(
        lambda c, _: _records(task, consts, c, chunk), carry, None, length=task.n_steps // chunk
    )
    t, x, f, f_ref = (r.reshape(-1) for r in recs)
    return Response(t, x, f, f_ref, jnp.asarray(task.f_desired, f.dtype), carry[0].failed)


def response(params: Any, task: Task) -> Response:
    """Returns the force response of impedance ``params`` (m, b, k) on ``task``: ``simulate``'s
    t, x, f, f_ref, f_desired and failed, bit for bit, in one compiled call that keeps only them
    (checked like ``simulate``)."""
    params = check_params(params)
    check_dtype(task, params.dtype)
    return _response(params, task)


class Explorer:
    """A figure of f(t) and f_r(t) of ``task`` with the impedance, k_env and f_d of the last
    ``update`` (``figure``, ``force_line``, ``reference_line``; ``params``, ``k_env``,
    ``f_desired`` and its metrics ``last``)."""

    def __init__(self, task: Task, params: tuple[float, float, float] = START, dpi: int = 80) -> None:
        self.task = task
        self.figure = Figure(figsize=(7.5, 3.6), dpi=dpi, layout="constrained")
        self.axes = self.figure.subplots()
        (self.force_line,) = self.axes.plot([], [], color="C0", lw=1.6, label="contact force f")
        (self.reference_line,) = self.axes.plot(
            [], [], color="C1", ls="--", lw=1.2, label="reference f_r = Gr(s) f_d"
        )
        self.axes.set(xlabel="time t (s)", ylabel="force (N)")
        self.axes.grid(alpha=0.3)
        self.axes.legend(loc="lower right", fontsize=8)
        self.last: dict[str, float] = {}
        self.update(*params, float(task.k_env), float(task.f_desired))

    def update(self, m: float, b: float, k: float, k_env: float, f_desired: float) -> dict[str, float]:
        """Simulates impedance (m, b, k) against a wall of ``k_env`` (N/m) pressing for
        ``f_desired`` (N), redraws the lines and returns the run's metrics (``jaxforce.metrics``)."""
        task = self.task.replace(k_env=float(k_env), f_desired=float(f_desired))
        run = response(jnp.asarray([m, b, k], dtype=jnp.result_type(float)), task)
        # metrics reads only Response's fields; op by op, as for a Trajectory, so the same bits
        self.last = {name: float(v) for name, v in metrics(cast(Trajectory, run)).items()}
        t = np.asarray(run.t)
        self.force_line.set_data(t, np.asarray(run.f))
        self.reference_line.set_data(t, np.asarray(run.f_ref))
        self.axes.relim()
        self.axes.autoscale_view()
        self.axes.set_xlim(t[0], t[-1])
        self.params, self.k_env, self.f_desired = (
            (float(m), float(b), float(k)),
            float(k_env),
            float(f_desired),
        )
        self.axes.set_title(
            f"k_env = {float(k_env):g} N/m, f_d = {float(f_desired):g} N, {params_label((m, b, k))}: "
            f"ISE {self.last['ise']:.4g} N² s, overshoot {self.last['overshoot_pct']:.1f} %",
            fontsize=9,
        )
        return self.last


def sliders(explorer: Explorer) -> Any:
    """Returns an ipywidgets box of log sliders for m, b, k (tune's bounds), k_env and a slider for
    f_d that redraw ``explorer``'s figure when moved (ImportError without ipywidgets)."""
    import ipywidgets as w
    from IPython.display import display

    (m0, b0, k0), k_env0, f_d0 = explorer.params, explorer.k_env, explorer.f_desired

    def log(description: str, value: float, low: float, high: float, unit: str) -> Any:
        return w.FloatLogSlider(
            value=value,
            base=10,
            min=np.log10(low),
            max=np.log10(high),
            step=0.01,
            description=description,
            readout_format=".3g",
            continuous_update=True,
            layout=w.Layout(width="480px"),
            tooltip=unit,
        )

    controls = {
        "m": log("m (kg)", m0, LOWER[0], UPPER[0], "kg"),
        "b": log("b (N s/m)", b0, LOWER[1], UPPER[1], "N s/m"),
        "k": log("k (N/m)", k0, LOWER[2], UPPER[2], "N/m"),
        "k_env": log("k_env (N/m)", k_env0, *K_ENV_RANGE, "N/m"),
        "f_desired": w.FloatSlider(
            value=f_d0,
            min=F_DESIRED_RANGE[0],
            max=F_DESIRED_RANGE[1],
            step=0.5,
            description="f_d (N)",
            layout=w.Layout(width="480px"),
        ),
    }

    def show(**values: float) -> None:
        explorer.update(**values)
        display(explorer.figure)

    return w.interactive(show, **controls)
