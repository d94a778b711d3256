"""The ``jaxforce`` command line: ``reproduce``, ``simulate`` and ``tune``.

Argument parsing and printing only; the work is done by ``jaxforce.experiments`` and the
library. Bad arguments (and ``ValueError`` from the library; an output directory that cannot
be written, checked before the run) exit with status 2 and one line on stderr naming the
argument; a run that cannot be done (out of memory, no JAX backend, every particle failed, a
write that fails during the run, any other error) exits with status 1 and one line; never a
traceback unless ``--debug``. Progress goes to stderr, results to stdout. ``docs/errors.md``
lists each case.

``reproduce`` resumes by default: the units of work that an interrupted run of the same
configuration finished in ``--out`` are loaded instead of computed again (the results are the
same bits), ``--fresh`` computes everything. Ctrl-C exits with status 130 and one line saying what
was kept; a second run into the same ``--out`` is refused (status 1); ``experiments.store``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tempfile
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from jaxforce.fusion import XLA_FUSIONS, xla_flags_with_fusion
from jaxforce.pso import MAX_INDEX

PLOT_SUFFIXES = (".png", ".pdf", ".svg")


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        _die(self.prog, message)


class _Usage(Exception):
    """A bad argument found after parsing (message names the argument)."""


class _Failed(Exception):
    """A run that cannot be done or gave no result (exit status 1)."""


def _die(prog: str, message: str, status: int = 2) -> None:
    one_line = " ".join(str(message).split())
    sys.stderr.write(f"{prog}: error: {one_line}\n")
    raise SystemExit(status)


# The largest seed jax.random.key takes (an int64) and the largest sizes XLA indexes (int32).
MAX_SEED = 2**63 - 1


# ------------------------------------------------------------------------------------------
# argument types (argparse prefixes their messages with "argument --flag:")


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def _nonnegative(text: str) -> float:
    value = _number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return value


def _integer(minimum: int, maximum: int = MAX_INDEX):
    allowed = f"an integer in [{minimum}, {maximum}]"  # the bound a value breaks, low or high

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        if value > maximum:
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return value

    parse.__name__ = allowed
    return parse


def _check_out_dir(path: str, flag: str = "--out") -> Path:
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".jaxforce-write-test-"):
            pass
    except OSError as e:
        raise _Usage(f"argument {flag}: cannot write to directory {path!r}: {e.strerror or e}") from None
    return p


def _check_plot_file(path: str | None, flag: str = "--plot") -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() not in PLOT_SUFFIXES:
        raise _Usage(
            f"argument {flag}: the file name must end in one of {', '.join(PLOT_SUFFIXES)}, got {path!r}"
        )
    if p.is_dir():
        raise _Usage(f"argument {flag}: {path!r} is a directory")
    _check_out_dir(str(p.parent) if str(p.parent) else ".", flag)
    return p


def cache_dir() -> Path:
    """Returns the per-user directory of the command's persistent compilation cache:
    ``$JAXFORCE_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxforce/xla``, else ``~/.cache/jaxforce/xla``."""
    if os.environ.get("JAXFORCE_CACHE_DIR"):
        return Path(os.environ["JAXFORCE_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxforce" / "xla"


def _use_compilation_cache(enabled: bool) -> None:
    """Points JAX's persistent compilation cache at ``cache_dir()`` for this process (the command
    only; ``import jaxforce`` never does), and keeps the traced programs in it
    (``experiments.programs``), so a second run loads its programs from disk instead of tracing
    and compiling them.
    A directory JAX_COMPILATION_CACHE_DIR already names is kept; ``--no-cache`` turns it off."""
    import jax

    if not enabled:
        jax.config.update("jax_enable_compilation_cache", False)
        return
    path = os.environ.get("JAX_COMPILATION_CACHE_DIR") or str(cache_dir())
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except OSError:
        return  # an unwritable cache is no reason to fail the run: it compiles as without one
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program the command compiles is worth keeping (JAX's default keeps those > 1 s).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    # ... and its traced programs too, so that a second run does not trace them again.
    from jaxforce.experiments import CACHE

    CACHE.store = Path(path) / "jaxforce-programs"


def _cores() -> int:
    """Returns the number of cores this process may run on (its CPU affinity where known)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _use_cpu_devices(n: int | None, one_per_core: bool) -> None:
    """Asks JAX for ``n`` host CPU devices, so that ``pso.minimize`` splits each evaluation of the
    swarm over every core. ``n`` None: one per core when ``one_per_core`` (the process is the
    command; a Python caller of ``main(argv)`` keeps its own setting) and XLA_FLAGS does not
    already say how many. For this process only (``import jaxforce`` never does); it must come
    before JAX's backend starts, and a backend already running keeps its devices."""
    import jax

    explicit = n is not None
    if n is None:
        if not one_per_core or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
            return
        n = _cores()
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        running = len(jax.devices("cpu"))
        if explicit and running != n:
            raise _Usage(
                f"argument --cpu-devices: JAX already runs in this process, on {running} CPU "
                "device(s); the count is taken before it starts"
            ) from None


def _use_fusion(fusion: str | None, is_command: bool) -> None:
    """Sets XLA_FLAGS for ``fusion`` (``xla_flags_with_fusion``) when this process is the command,
    or when ``--xla-fusion`` is given; XLA reads it when its backend starts, so it must come
    before any computation (a running backend keeps what it read)."""
    if fusion is None and not is_command:
        return
    os.environ["XLA_FLAGS"] = xla_flags_with_fusion(os.environ.get("XLA_FLAGS", ""), fusion)


ROBOTS = ("puma560", "ur5", "panda")


def _arm_arguments(p: argparse.ArgumentParser) -> None:
    """Adds --robot, --urdf, --base-link, --tip-link and --wall-normal to a sub-command."""
    p.add_argument(
        "--robot",
        choices=ROBOTS,
        default=None,
        help="the arm (default: puma560, the paper's); ur5 and panda press down on a table",
    )
    p.add_argument(
        "--urdf",
        metavar="PATH",
        default=None,
        help="the serial chain of a URDF file instead of --robot (jaxforce.from_urdf); it starts "
        "at the tool point of the middle of its joint limits and presses down on a table",
    )
    p.add_argument(
        "--base-link", metavar="LINK", default=None, help="with --urdf: the chain's base (default: the root)"
    )
    p.add_argument(
        "--tip-link", metavar="LINK", default=None, help="with --urdf: the chain's tip (default: the leaf)"
    )
    p.add_argument(
        "--wall-normal",
        type=_number,
        nargs=3,
        default=None,
        metavar=("NX", "NY", "NZ"),
        help="direction the tool presses in (normalised; default: the robot's, +x for the "
        "PUMA); the wall lies 0.1 m beyond the start point along it",
    )


def _task(args: argparse.Namespace):
    """Returns the Task of a simulate/tune command line."""
    import jax
    import numpy as np

    import jaxforce as jf
    from jaxforce.task import check_dtype

    if args.urdf is None:
        if args.base_link is not None or args.tip_link is not None:
            raise _Usage("argument --base-link/--tip-link: only with --urdf")
        args.robot = args.robot or "puma560"
        robot = getattr(jf, args.robot)()
    else:
        if args.robot is not None:
            raise _Usage("argument --urdf: not allowed with argument --robot")
        try:
            robot = jf.from_urdf(args.urdf, args.base_link, args.tip_link)
        except ValueError as e:
            raise _Usage(f"argument --urdf: {e}") from None
        args.robot = f"{robot.name} ({args.urdf})"
    options: dict[str, Any] = dict(robot=robot, k_env=args.k_env, duration=args.duration)
    if args.wall_normal is not None:
        n = np.asarray(args.wall_normal, dtype=float)
        if not np.linalg.norm(n) > 0:
            raise _Usage("argument --wall-normal: must not be the zero vector")
        options["wall_normal"] = tuple(n / np.linalg.norm(n))
    task = jf.Task(**options)
    check_dtype(task, np.result_type(jax.numpy.result_type(float)))  # the dtype the CLI runs in
    return task


# ------------------------------------------------------------------------------------------
# the parser


def build_parser() -> argparse.ArgumentParser:
    """Returns the ``jaxforce`` parser with its three sub-commands."""
    from jaxforce.experiments import QUICK, SWEEP_K_ENVS
    from jaxforce.pso import VARIANTS
    from jaxforce.tune import ITERS, N_PARTICLES

    parser = _Parser(
        prog="jaxforce",
        description=(
            "PUMA 560 impedance force control on a spring wall, with (m, b, k) tuned by particle "
            "swarm optimisation (Thunyajareern et al.). Run 'jaxforce reproduce' to regenerate the "
            "paper's figures and the stiffness sweep."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=_Parser)

    common = _Parser(add_help=False)
    common.add_argument("--quiet", action="store_true", help="no progress messages on stderr")
    common.add_argument(
        "--debug", action="store_true", help="on an error, print the full traceback (for bug reports)"
    )
    common.add_argument(
        "--cpu-devices",
        type=_integer(1),
        default=None,
        metavar="N",
        help="host CPU devices JAX creates, the swarm's evaluation being split over all devices "
        "(default: one per core this process may use; XLA_FLAGS' "
        "--xla_force_host_platform_device_count, if set, is kept unless this is given)",
    )
    common.add_argument(
        "--xla-fusion",
        choices=XLA_FUSIONS,
        default=None,
        help="XLA CPU's fusion: 'multi-output' (the default for the command) fuses each value once "
        "and merges sibling loops, 'default' is XLA's own (it copies cheap producers into every "
        "user); an XLA_FLAGS that already sets --xla_backend_extra_options is kept unless this is given",
    )
    common.add_argument(
        "--no-cache",
        action="store_true",
        help="do not use the persistent compilation cache (default: on, in $JAXFORCE_CACHE_DIR "
        "or ~/.cache/jaxforce/xla; a second run then loads its compiled programs from disk)",
    )

    r = sub.add_parser(
        "reproduce",
        parents=[common],
        help="the paper's figures 3-8, the stiffness sweep and results.md",
        description=(
            "Tune (m, b, k) with the standard PSO and with the comparison variant for every seed and "
            f"every k_env in {', '.join(f'{k:g}' for k in SWEEP_K_ENVS)} N/m (one vmapped call per "
            "variant), simulate fixed (tuned at 500 N/m) vs re-tuned gains, and write "
            "fig3_fitness.png ... fig8_fixed_k1000.png, sweep.png, results.md and results.json "
            "into --out. Takes a few minutes on a laptop CPU at the default sizes."
        ),
    )
    r.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    r.add_argument(
        "--seed",
        type=_integer(0, MAX_SEED),
        default=0,
        metavar="N",
        help="master PRNG seed: every random stream (PSO restarts, robust tuning, "
        "noise) is a named sub-key of it (default: 0)",
    )
    r.add_argument(
        "--particles",
        type=_integer(1),
        default=None,
        metavar="N",
        help="PSO swarm size (default: 10, the paper's)",
    )
    r.add_argument(
        "--iters",
        type=_integer(1, MAX_INDEX - 1),
        default=None,
        metavar="N",
        help="PSO iterations (default: 15, the paper's)",
    )
    r.add_argument(
        "--variant",
        choices=VARIANTS,
        default="paper",
        help="PSO compared with the standard one and shown in Fig. 3 (default: paper)",
    )
    r.add_argument(
        "--seeds",
        type=_integer(1),
        default=None,
        metavar="N",
        help="PSO restarts per variant, run in one vmapped call (default: 8)",
    )
    r.add_argument(
        "--duration",
        type=_positive,
        default=None,
        metavar="S",
        help="simulated horizon in seconds (default: 2.0, the paper's)",
    )
    r.add_argument(
        "--extended",
        action="store_true",
        help=(
            "also run the beyond-the-paper studies (robust tuning, a mid-task stiffness "
            "switch with online re-tuning, model mismatch and noise) into the same "
            "directory: extended.md, extended.json, robust.png, switch.png, "
            "mismatch.png (about 20 minutes on a 2-core CPU; with --quick, minutes)"
        ),
    )
    r.add_argument(
        "--quick",
        action="store_true",
        help=(
            "reduced sizes for a smoke test: "
            + ", ".join(f"{k.replace('n_', '')} {v}" for k, v in QUICK.items())
            + " (explicit options still win)"
        ),
    )
    r.add_argument(
        "--fresh",
        action="store_true",
        help="compute everything again: by default a run resumes from the units of work (PSO grids, "
        "studies) that an interrupted run of the same configuration finished in --out/.jaxforce-units "
        "(same results, bit for bit); a changed configuration is detected and never mixed in",
    )

    s = sub.add_parser(
        "simulate",
        parents=[common],
        help="simulate one (m, b, k) and print its metrics",
        description="Simulate the closed loop for impedance (m, b, k) against a wall "
        "of stiffness --k-env and print ISE, overshoot, settling time ...",
    )
    s.add_argument(
        "--k-env",
        type=_nonnegative,
        default=500.0,
        metavar="N_PER_M",
        help="wall stiffness in N/m (default: 500)",
    )
    _arm_arguments(s)
    s.add_argument("--m", type=_positive, required=True, metavar="KG", help="impedance mass (kg, > 0)")
    s.add_argument(
        "--b", type=_nonnegative, required=True, metavar="NS_PER_M", help="impedance damping (N s/m, >= 0)"
    )
    s.add_argument(
        "--k", type=_nonnegative, required=True, metavar="N_PER_M", help="impedance stiffness (N/m, >= 0)"
    )
    s.add_argument(
        "--duration",
        type=_positive,
        default=2.0,
        metavar="S",
        help="simulated horizon in seconds (default: 2.0)",
    )
    s.add_argument("--plot", metavar="FILE", help="also write force and position plots (.png, .pdf, .svg)")
    s.add_argument("--json", action="store_true", help="print machine-readable JSON")

    t = sub.add_parser(
        "tune",
        parents=[common],
        help="tune (m, b, k) by PSO for one wall stiffness",
        description="Tune the impedance (m, b, k) by PSO on the ISE (eq. 23) for a "
        "wall of stiffness --k-env; prints the parameters, fitness and "
        "timing (compilation apart).",
    )
    t.add_argument(
        "--k-env",
        type=_nonnegative,
        default=None,
        metavar="N_PER_M",
        help="wall stiffness in N/m (default: 500, or the --task file's)",
    )
    _arm_arguments(t)
    t.add_argument(
        "--task",
        metavar="FILE",
        default=None,
        help="the task from a JSON or TOML file of Task fields (jaxforce.taskfile); --k-env and "
        "--duration still apply when given",
    )
    t.add_argument(
        "--space",
        metavar="FILE",
        default=None,
        help="search the entries of a JSON or TOML space file (jaxforce.Space) instead of the (m, b, k) box",
    )
    t.add_argument(
        "--export",
        nargs=2,
        metavar=("FORMAT", "FILE"),
        default=None,
        help="also write the tuned controller's parameters as YAML: FORMAT one of "
        "ros2-admittance, franka-impedance (docs/export.md)",
    )
    t.add_argument(
        "--particles",
        type=_integer(1),
        default=N_PARTICLES,
        metavar="N",
        help=f"swarm size (default: {N_PARTICLES}, as jaxforce.tune; the paper's: 10)",
    )
    t.add_argument(
        "--iters",
        type=_integer(1, MAX_INDEX - 1),
        default=ITERS,
        metavar="N",
        help=f"PSO iterations (default: {ITERS}, as jaxforce.tune; the paper's: 15)",
    )
    t.add_argument(
        "--seed", type=_integer(0, MAX_SEED), default=0, metavar="N", help="PRNG seed (default: 0)"
    )
    t.add_argument(
        "--refine-steps",
        type=_integer(0),
        default=0,
        metavar="N",
        help="Adam steps polishing the PSO result (default: 0); compiling the "
        "gradient of the closed loop takes minutes on a CPU",
    )
    t.add_argument(
        "--variant",
        choices=VARIANTS,
        default="standard",
        help="'standard' (log-space, decreasing inertia) or 'paper' (eq. 19-22 as printed)",
    )
    t.add_argument(
        "--duration",
        type=_positive,
        default=None,
        metavar="S",
        help="simulated horizon in seconds (default: 2.0, or the --task file's)",
    )
    t.add_argument("--plot", metavar="FILE", help="also plot the tuned response (.png, .pdf, .svg)")
    t.add_argument("--json", action="store_true", help="print machine-readable JSON")
    return parser


# ------------------------------------------------------------------------------------------
# commands


def _progress(args: argparse.Namespace):
    from jaxforce.experiments import Progress, StderrProgress

    return Progress() if args.quiet else StderrProgress()


def _clean(x: Any) -> Any:
    """JSON-safe copy: NumPy/JAX scalars to Python numbers, non-finite to None."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if hasattr(x, "shape") and getattr(x, "shape", None) == ():
        x = x.item()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    return x


def _print_metrics(header: str, m: dict) -> None:
    from jaxforce.experiments import METRIC_UNITS

    print(header)
    for name, value in m.items():
        v = float(value)
        print(f"  {name:<20} {v:>12.6g} {METRIC_UNITS.get(name, '')}")


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from jaxforce import experiments as E
    from jaxforce.experiments import store

    out = _check_out_dir(args.out)
    sizes: dict[str, Any] = dict(E.QUICK) if args.quick else {}
    for name, value in (
        ("n_particles", args.particles),
        ("iters", args.iters),
        ("n_seeds", args.seeds),
        ("duration", args.duration),
    ):
        if value is not None:
            sizes[name] = value
    config = E.Config(seed=args.seed, variant=args.variant, **sizes)
    progress = _progress(args)
    try:
        with store.interruptible(), store.lock(out):
            results = E.reproduce(out, config, progress, extended=args.extended, resume=not args.fresh)
            print(E.sweep_table(results))
            print(f"wrote {', '.join(E.OUTPUT_FILES)} to {out}/ in {results.timings.total_s:.0f} s")
            if args.extended:
                extended = E.reproduce_extended(out, config, results, progress)
                print(f"wrote {', '.join(E.EXTENDED_OUTPUT_FILES)} to {out}/ in {extended.total_s:.0f} s")
    except store.Locked as e:
        raise _Failed(str(e)) from None
    return 0


def _interrupted(args: argparse.Namespace) -> str:
    """Returns the line that says what an interrupted command kept (reproduce: its units)."""
    if args.command != "reproduce":
        return "interrupted"
    from jaxforce.experiments import store

    units = Path(args.out) / store.UNITS
    kept = store.kept(units) if units.is_dir() else ()
    if not kept:
        return "interrupted before a unit of work finished; nothing was kept"
    return (
        f"interrupted; kept {len(kept)} finished unit(s) of work ({', '.join(kept)}) in {units}/: "
        "run the same command again to resume"
    )


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    import jaxforce as jf
    from jaxforce import experiments as E
    from jaxforce._checks import check_params

    plot = _check_plot_file(args.plot)
    task = _task(args)
    params = check_params(np.array([args.m, args.b, args.k]))  # before any progress: one line if bad
    progress = _progress(args)
    progress.stage("simulating (the first call compiles the closed loop: ~10 s on a CPU) ...")
    traj = jf.simulate(params, task)
    m = {k: float(v) for k, v in jf.metrics(traj).items()}
    failed = bool(traj.failed)
    if plot is not None:
        E.response_figure(traj, args.k_env, [args.m, args.b, args.k]).savefig(plot, dpi=E.DPI)
        progress.stage(f"wrote {plot}")
    if args.json:
        print(
            json.dumps(
                _clean(
                    {
                        "robot": args.robot,
                        "k_env": args.k_env,
                        "params": {"m": args.m, "b": args.b, "k": args.k},
                        "duration": args.duration,
                        "failed": failed,
                        "metrics": m,
                        "units": E.METRIC_UNITS,
                    }
                ),
                indent=1,
            )
        )
    else:
        _print_metrics(
            f"{args.robot}, k_env = {args.k_env:g} N/m, {E.params_label([args.m, args.b, args.k])}, "
            f"T = {args.duration:g} s" + (" — FAILED (left the workspace or blew up)" if failed else ""),
            m,
        )
    return 0


def _cmd_tune(args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    import jaxforce as jf
    from jaxforce import experiments as E

    plot = _check_plot_file(args.plot)
    task, space = _tune_task_and_space(args)
    export_format, export_path = _check_export(args.export)
    progress = _progress(args)
    result, timing = E.tune_timed(
        task,
        jax.random.key(args.seed),
        args.particles,
        args.iters,
        variant=args.variant,
        refine_steps=args.refine_steps,
        progress=progress,
        space=space,
    )
    values = None if space is None else {name: float(result.values[name]) for name in space.names}
    if space is not None:
        tuned, task = space.resolve(values, task)  # the controller the values describe
        params = [float(v) for v in np.asarray(tuned)]
    else:
        params = [float(v) for v in np.asarray(result.params)]
    hist = np.asarray(result.swarm.history_gbest)
    info = {
        "robot": args.robot,
        "k_env": args.k_env,
        "variant": args.variant,
        "n_particles": args.particles,
        "iters": args.iters,
        "seed": args.seed,
        "refine_steps": args.refine_steps,
        "duration": args.duration,
        "params": {"m": params[0], "b": params[1], "k": params[2]},
        **({} if values is None else {"values": values, "space": args.space, "task": args.task}),
        "fitness": float(result.fitness),
        "pso_fitness": float(result.pso_fitness),
        "settle_iteration": E.settle_iteration(hist),
        "last_improvement": E.last_improvement(hist),
        "history_gbest": [float(v) for v in hist],
        "devices": jax.device_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "compile_s": timing.compile_s,
        "run_s": timing.run_s,
        "particles_per_s": timing.simulations_per_s,
    }
    if plot is not None:
        traj = jf.simulate(jax.numpy.asarray(params), task)
        E.response_figure(traj, args.k_env, params).savefig(plot, dpi=E.DPI)
        progress.stage(f"wrote {plot}")
    if export_format is not None and export_path is not None and not bool(result.all_failed):
        from jaxforce.export import export

        export(params, task, export_format, export_path)
        info["export"] = {"format": export_format, "file": str(export_path)}
        progress.stage(f"wrote {export_path}")
    if args.json:
        print(json.dumps(_clean(info), indent=1))
        _fail_if_all_failed(result, task)
        return 0
    print(
        f"{args.robot}, k_env = {args.k_env:g} N/m, {args.variant} PSO, {args.particles} particles × "
        f"{args.iters} iterations, seed {args.seed}"
        + (f", {args.refine_steps} refinement steps" if args.refine_steps else "")
        + f", on {info['devices']} {jax.devices()[0].platform} device{'s' if info['devices'] > 1 else ''}"
    )
    print(f"  tuned {E.params_label(params)}")
    if values is not None:
        print("  values " + ", ".join(f"{name} = {v:.6g}" for name, v in values.items()))
    print(f"  ISE {info['fitness']:.6g} N² s (after PSO {info['pso_fitness']:.6g})")
    print(
        f"  gbest within 1 % of its final value from iteration {info['settle_iteration']} "
        f"(0 = initial swarm); last improvement at iteration {info['last_improvement']}"
    )
    print(
        f"  compile {timing.compile_s:.1f} s{' (reused)' if timing.reused else ''}, tuning "
        f"{timing.run_s:.2f} s, {timing.simulations_per_s:.3g} particle simulations/s"
        + (" (PSO only)" if args.refine_steps else "")
    )
    _fail_if_all_failed(result, task)
    return 0


EXPORT_FORMATS = ("ros2-admittance", "franka-impedance")  # franka-force needs PI gains jaxforce lacks


def _check_export(export: list[str] | None) -> tuple[str | None, Path | None]:
    """Returns (format, path) of --export, checked before the tune runs (_Usage naming it)."""
    if export is None:
        return None, None
    fmt, path = export
    if fmt not in EXPORT_FORMATS:
        raise _Usage(f"argument --export: FORMAT must be one of {EXPORT_FORMATS}, got {fmt!r}")
    if Path(path).suffix not in (".yaml", ".yml"):
        raise _Usage(f"argument --export: FILE must end in .yaml or .yml, got {path!r}")
    if not Path(path).parent.is_dir():
        raise _Usage(f"argument --export: no folder {str(Path(path).parent)!r} to write {path!r} in")
    try:
        import yaml  # noqa: F401
    except ImportError:
        raise _Usage(
            "argument --export: writing YAML needs PyYAML (pip install 'jaxforce[export]')"
        ) from None
    return fmt, Path(path)


def _tune_task_and_space(args: argparse.Namespace):
    """Returns (Task, Space or None) of a tune command line: --task/--space files or the flags."""
    import jax
    import numpy as np

    from jaxforce import taskfile
    from jaxforce.task import check_dtype

    space = None
    if args.space is not None:
        try:
            space = taskfile.load_space(args.space)
        except ValueError as e:
            raise _Usage(f"argument --space: {e}") from None
    if args.task is None:
        args.k_env = 500.0 if args.k_env is None else args.k_env
        args.duration = 2.0 if args.duration is None else args.duration
        task = _task(args)
    else:
        given = [
            f
            for f, v in (("--robot", args.robot), ("--urdf", args.urdf), ("--wall-normal", args.wall_normal))
            if v
        ]
        if given:
            raise _Usage(f"argument {given[0]}: not allowed with argument --task (the file gives the arm)")
        try:
            task = taskfile.load_task(args.task)
            changes = {n: v for n, v in (("k_env", args.k_env), ("duration", args.duration)) if v is not None}
            task = task.replace(**changes) if changes else task
        except ValueError as e:
            raise _Usage(f"argument --task: {e}") from None
        check_dtype(task, np.result_type(jax.numpy.result_type(float)))
        args.robot, args.k_env, args.duration = (
            f"{task.robot.name} ({args.task})",
            float(task.k_env),
            task.duration,
        )
    if space is not None:
        try:
            space.check(task)
        except ValueError as e:
            raise _Usage(f"argument --space: {e}") from None
    return task, space


def _fail_if_all_failed(result: Any, task: Any) -> None:
    from jaxforce.task import failure_hint

    if bool(result.all_failed):
        raise _Failed(
            f"every particle failed (ISE = +inf), so the tuned (m, b, k) mean nothing. {failure_hint(task)}"
        )


_COMMANDS = {"reproduce": _cmd_reproduce, "simulate": _cmd_simulate, "tune": _cmd_tune}


# Task fields and the flags that set them, so that a library message names the flag.
FLAGS = {
    "k_env": "--k-env",
    "duration": "--duration",
    "wall_normal": "--wall-normal",
    "x_wall": "--wall-normal",
    "x_goal": "--wall-normal",
    "start": "--robot",
    "params": "--m/--b/--k",
}


def _usage_message(message: str) -> str:
    """Returns a library ValueError's message prefixed with the flag it is about, when known."""
    found = re.match(r"(?:Task\.)?(\w+)", message)
    flag = FLAGS.get(found.group(1)) if found else None
    return f"argument {flag}: {message}" if flag and not message.startswith("argument") else message


def _runtime_message(e: BaseException) -> str:
    """Returns one line saying why a run could not be done."""
    text = " ".join(str(e).split())
    if isinstance(e, MemoryError) or "RESOURCE_EXHAUSTED" in text or "Out of memory" in text:
        why = text or "the allocation failed"
        return f"out of memory: {why} (use fewer --particles or a shorter --duration)"
    if isinstance(e, OSError):
        name = f" {e.filename!r}" if e.filename else ""
        return f"cannot write{name}: {e.strerror or text}"
    first = text.split(". ")[0][:300] if text else "(no message)"
    return f"{type(e).__name__}: {first} (run with --debug for the traceback)"


def _require_backend() -> None:
    """Starts JAX's backend; _Failed with one line when there is none (e.g. JAX_PLATFORMS=cuda
    without a GPU)."""
    import jax

    try:
        jax.devices()
    except Exception as e:  # JAX raises RuntimeError, or a bare AssertionError for a missing plugin
        platforms = os.environ.get("JAX_PLATFORMS", "")
        raise _Failed(
            f"no usable JAX backend (JAX_PLATFORMS={platforms!r}): "
            f"{' '.join(str(e).split()) or type(e).__name__}; unset JAX_PLATFORMS to use the CPU, or "
            "install the accelerator's jax plugin"
        ) from None


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the ``jaxforce`` command line; returns the exit status: 0, 1 (the run could not be
    done or failed), 2 (bad arguments) or 130 (interrupted). Errors are one line on stderr;
    ``--debug`` adds the traceback. ``argv`` None (the console script, ``python -m jaxforce``)
    reads ``sys.argv`` and makes one CPU device per core unless ``--cpu-devices`` says otherwise;
    an explicit ``argv`` (a Python caller) leaves the device count alone unless it is given."""
    parser = build_parser()
    args = parser.parse_args(argv)
    prog = f"{parser.prog} {args.command}"
    try:
        _use_fusion(args.xla_fusion, is_command=argv is None)
        _use_cpu_devices(args.cpu_devices, one_per_core=argv is None)
        _use_compilation_cache(not args.no_cache)
        _require_backend()
        return _COMMANDS[args.command](args)
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: {_interrupted(args)}\n")
        return 130
    except Exception as e:
        if isinstance(e, _Usage):
            status, message = 2, str(e)
        elif isinstance(e, ValueError):  # the library's validation ("Task.k_env must be ...")
            status, message = 2, _usage_message(str(e))
        elif isinstance(e, _Failed):
            status, message = 1, str(e)
        else:
            status, message = 1, _runtime_message(e)
        if args.debug:
            traceback.print_exc()
        _die(prog, message, status)
    return 0


if __name__ == "__main__":
    sys.exit(main())
