"""Task validation: every invalid field raises a ValueError that names it and the allowed range."""

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import jaxforce as jf
from jaxforce.robust import in_environment

BAD = [
    ("dt", 0.0),
    ("dt", -1e-3),
    ("dt", float("nan")),
    ("duration", 0.0),
    ("duration", float("inf")),
    ("duration", 1e-5),
    ("k_env", -1.0),
    ("k_env", float("nan")),
    ("b_env", -0.5),
    ("x_wall", float("inf")),
    ("start", (0.5, 0.0)),
    ("start", (5.0, 0.0, 0.0)),
    ("start", (0.0, 0.0, 0.0)),
    ("ramp_slope", 0.0),
    ("x_goal", 0.3),
    ("x_goal", float("nan")),
    ("f_desired", -1.0),
    ("ref_time_constant", 0.0),
    ("K1", (1.0,) * 5),
    ("K1", (1.0, 1, 1, 1, 1, -1)),
    ("K2", (1.0, 1, 1, 1, 1, float("nan"))),
    ("feedforward", "acceleration"),
    ("ik_iters", 0),
    ("ik_iters", 1.5),
    ("ik_damping", -1.0),
    ("ik_gain", 0.0),
    ("integrator", "rk45"),
    ("robot", "puma"),
    ("plant", 3),
]


@pytest.mark.parametrize("field, value", BAD)
def test_invalid_field_raises_naming_it(field, value):
    with pytest.raises(ValueError, match=rf"Task\.{field} must be"):
        jf.Task(**{field: value})


def test_defaults_are_the_papers_case():
    t = jf.Task()
    assert (t.k_env, t.x_wall, t.f_desired, t.ref_time_constant, t.ramp_slope) == (500.0, 0.6, 30.0, 0.2, 0.8)
    np.testing.assert_array_equal(t.start, [0.5, -0.1501, 0.0])
    np.testing.assert_array_equal(t.K1, [1000, 100, 100, 10, 10, 10])
    np.testing.assert_array_equal(t.K2, [50, 20, 20, 1, 1, 1])
    assert t.n_steps == 2000 and t.feedforward == "velocity" and t.integrator == "euler"


def test_task_is_a_pytree_with_static_structure():
    t = jf.Task()
    leaves, treedef = jax.tree.flatten(t)
    rebuilt = jax.tree.unflatten(treedef, leaves)
    assert rebuilt.k_env == t.k_env and rebuilt.n_steps == t.n_steps
    assert jax.tree.structure(t.replace(k_env=1000.0)) == treedef
    assert jax.tree.structure(t.replace(integrator="rk4")) != treedef


def test_flat_names_build_and_read_the_sub_configs():
    key = jax.random.key(0)
    t = jf.Task(
        k_env=1000.0,
        x_wall=0.61,
        switch_time=1.0,
        k_env_after=2000.0,
        sensor_delay=2,
        force_noise_std=0.5,
        noise_key=key,
    )
    assert isinstance(t.wall, jf.task.Wall) and (t.k_env, t.x_wall) == (1000.0, 0.61)
    assert (t.switch.time, t.switch.k_env_after, t.switch_time) == (1.0, 2000.0, 1.0)
    assert (t.sensor.delay, t.sensor_delay, t.force_noise_std) == (2, 2, 0.5)
    plain = jf.Task()
    assert plain.sensor is None and plain.switch is None and plain.adapter is None
    assert (plain.sensor_delay, plain.switch_time, plain.schedule) == (0, float("inf"), None)
    # a switch that changes nothing and a sensor without noise or delay stay off
    assert jf.Task(switch_time=1.0).switch is None and jf.Task(force_noise_std=0.0).sensor is None
    assert t.replace(k_env=300.0).wall.normal.tolist() == [1.0, 0.0, 0.0]
    assert t.replace(sensor_delay=0, noise_key=None, force_noise_std=0.0).sensor is None  # as Task(...)


def test_static_fields_are_marked_on_the_fields_and_each_sub_config_validates_itself():
    import dataclasses

    static = {f.name for f in dataclasses.fields(jf.Task) if f.metadata.get("static")}
    assert static == {"dt", "duration", "feedforward", "ik_iters", "integrator", "robot", "orientation"}
    assert [f.name for f in dataclasses.fields(jf.task.Sensor) if f.metadata.get("static")] == ["delay"]
    with pytest.raises(ValueError, match=r"Task\.wall_normal must be"):
        jf.task.Wall(normal=(1.0, 1.0, 0.0))
    with pytest.raises(ValueError, match=r"Task\.rls_forgetting must be"):
        jf.Task(rls_forgetting=0.9)  # no schedule: the adapter is off
    with pytest.raises(ValueError, match=r"Task\.sensor_delay must be"):
        jf.Task(sensor_delay=101)


def test_x_goal_is_checked_along_a_tilted_wall_normal():
    n = (0.0, 1.0, 0.0)  # press along +y: the start's coordinate is y = -0.1501
    t = jf.Task(wall_normal=n, x_wall=-0.05, x_goal=-0.05)
    assert float(t.x_goal) == -0.05
    with pytest.raises(ValueError, match=r"Task\.x_goal must be"):
        jf.Task(wall_normal=n, x_wall=-0.05, x_goal=-0.2)


def _as_from_dh(robot, name):
    from tests.test_kinematics import _dh_args

    args = _dh_args(robot)
    return jf.from_dh(**{**args, "armature": robot.armature, "name": name})


def _as_toolbox(robot, name, monkeypatch):
    import sys
    import types

    from tests.test_kinematics import _fake_toolbox_robot

    monkeypatch.setitem(sys.modules, "roboticstoolbox", types.ModuleType("roboticstoolbox"))
    fake = _fake_toolbox_robot(robot)
    fake.name = name
    return jf.from_roboticstoolbox(fake)


BUILDERS = {
    "replace": lambda robot, name, mp: dataclasses.replace(robot, name=name),
    "from_dh": lambda robot, name, mp: _as_from_dh(robot, name),
    "from_roboticstoolbox": _as_toolbox,
}


@pytest.mark.parametrize("builder", sorted(BUILDERS))
def test_a_task_builds_for_an_arm_without_presets(builder, monkeypatch):
    ur5 = jf.ur5(armature=False)  # the toolbox stand-in carries no motor parameters
    arm = BUILDERS[builder](ur5, "myarm", monkeypatch)
    preset = jf.task.ROBOT_DEFAULTS["UR5"]
    t = jf.Task(robot=arm, **preset)
    truth = jf.Task(robot=ur5)  # the same tables under their preset name: an independent build
    assert t.robot.name == "myarm"
    for name in ("start", "K1", "K2", "wall_normal", "x_wall", "x_goal", "k_env"):
        np.testing.assert_array_equal(getattr(t, name), getattr(truth, name), err_msg=name)
    for x, y in zip(jax.tree.leaves(t.robot), jax.tree.leaves(ur5)):
        np.testing.assert_array_equal(x, y)


def test_an_arm_without_presets_gets_the_rule_and_reports_it(x64):
    """The rule: the tool point of q_nominal (here independently the preset's rounded start),
    n = -z, K1 = ω², K2 = 2ω at ω = BANDWIDTH (the presets' 400 and 40), all in the repr."""
    arm = dataclasses.replace(jf.ur5(), name="myarm")
    t = jf.Task(robot=arm)
    np.testing.assert_allclose(t.start, jf.task.ROBOT_DEFAULTS["UR5"]["start"], atol=1e-3)
    np.testing.assert_allclose(t.start, np.asarray(jf.fk(arm, arm.q_nominal))[:3, 3], atol=1e-12)
    assert tuple(t.wall_normal) == (0.0, 0.0, -1.0) and jf.task.BANDWIDTH == 20.0
    assert tuple(t.K1) == (400.0,) * 6 and tuple(t.K2) == (40.0,) * 6
    assert float(t.x_wall) == pytest.approx(-t.start[2] + jf.task.WALL_GAP)
    for shown in (
        "start=array([0.4869 ",
        "normal=array([ 0.,  0., -1.])",
        "K1=array([400., ",
        "K2=array([40., ",
    ):
        assert shown in repr(t)
    given = jf.Task(robot=arm, K1=(100.0,) * 6)  # what is given wins, the rest from the rule
    assert tuple(given.K1) == (100.0,) * 6 and tuple(given.K2) == (40.0,) * 6


# --- replace is the constructor: Task(**a).replace(**b) == Task(**{**a, **b}) ---------------------

POOL = {
    "k_env": (300.0, 1000.0),
    "b_env": (0.0, 5.0),
    "x_wall": (0.58, 0.65),
    "x_goal": (0.6, 0.62),
    "start": ((0.5, -0.1501, 0.05), (0.55, -0.1501, 0.0)),
    "wall_normal": ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0)),
    "f_desired": (20.0, 40.0),
    "ramp_slope": (0.5,),
    "K1": ((900.0, 100.0, 100.0, 10.0, 10.0, 10.0),),
    "K2": ((40.0, 20.0, 20.0, 1.0, 1.0, 1.0),),
    "switch_time": (1.0,),
    "k_env_after": (2000.0,),
    "sensor_delay": (0, 2),
    "x_wall_after": (0.62,),
    "ik_damping": (1e-2,),
    "wall": (jf.task.Wall(normal=(1.0, 0.0, 0.0), offset=0.61, k_env=800.0),),
    "dt": (5e-4,),
    "integrator": ("rk4",),
    "robot": ("puma560", "ur5"),
}


def _draw(data, label):
    names = data.draw(st.sets(st.sampled_from(sorted(POOL)), max_size=6), label=label)
    picked = {n: data.draw(st.sampled_from(POOL[n]), label=f"{label}.{n}") for n in sorted(names)}
    if "k_env_after" in picked or "x_wall_after" in picked:
        picked.setdefault("switch_time", 1.0)
    if "robot" in picked:
        picked["robot"] = getattr(jf, picked["robot"])()
    return picked


def _outcome(make):
    try:
        return make()
    except ValueError as err:
        return str(err)


def _same(t1, t2) -> None:
    """Asserts that two Tasks hold the same fields: one pytree structure (the static fields and the
    sub-configs that are on) and equal leaves."""
    assert jax.tree.structure(t1) == jax.tree.structure(t2)
    for x, y in zip(jax.tree.leaves(t1), jax.tree.leaves(t2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_replace_gives_what_the_constructor_gives(data):
    a, b = _draw(data, "a"), _draw(data, "b")
    first = _outcome(lambda: jf.Task(**a))
    assume(isinstance(first, jf.Task))
    if "wall" in b:  # a Wall object in the changes replaces what the flat names said of the wall
        a = {n: v for n, v in a.items() if jf.task.FLAT.get(n, ("",))[0] != "wall"}
    got, want = _outcome(lambda: first.replace(**b)), _outcome(lambda: jf.Task(**{**a, **b}))
    if isinstance(want, str):
        assert got == want
    else:
        _same(got, want)


def test_replace_derives_the_wall_and_the_goal_like_the_constructor():
    t = jf.Task()
    assert float(t.replace(x_wall=0.65).x_goal) == 0.65  # was 0.6: the old goal kept
    moved = t.replace(start=(0.45, -0.1501, 0.0))
    assert float(moved.x_wall) == pytest.approx(0.55, abs=1e-15)  # 0.1 m beyond the new start
    tilted = t.replace(wall_normal=(0.0, 1.0, 0.0))  # was an error on the old wall at x = 0.6
    assert float(tilted.x_wall) == pytest.approx(-0.1501 + 0.1, abs=1e-15)
    kept = jf.Task(x_goal=0.62).replace(x_wall=0.65)
    assert (float(kept.x_goal), float(kept.x_wall)) == (0.62, 0.65)  # a goal the user set stays


def test_which_fields_were_given_does_not_split_the_jit_cache():
    traces = []

    @jax.jit
    def f(task):
        traces.append(1)
        return task.k_env * task.x_wall

    for t in (jf.Task(), jf.Task(x_wall=0.6), jf.Task().replace(k_env=700.0), jf.Task(x_goal=0.6)):
        f(t)
    assert len(traces) == 1


# --- numbers: one program for any real scalar type, and no bool or string taken for a number -----

SCALARS = (
    "k_env",
    "b_env",
    "x_wall",
    "x_goal",
    "ramp_slope",
    "f_desired",
    "ref_time_constant",
    "ik_damping",
    "ik_gain",
    "posture_gain",
    "force_noise_std",
    "switch_time",
    "k_env_after",
    "x_wall_after",
    "rls_forgetting",
    "retune_ratio",
)
VECTORS = ("start", "wall_normal", "K1", "K2")
STATIC = ("dt", "duration", "ik_iters", "sensor_delay")


def _with(field, value):
    """The Task fields that make ``field`` take effect (its feature on) with ``value``."""
    extra = {
        "k_env_after": {"switch_time": 1.0},
        "x_wall_after": {"switch_time": 1.0},
        "switch_time": {"k_env_after": 2000.0},
        "force_noise_std": {"noise_key": jax.random.key(0)},
        "rls_forgetting": {"schedule": jf.adapt.GainSchedule(np.array([500.0]), np.array([[1.0, 60, 10]]))},
        "retune_ratio": {"schedule": jf.adapt.GainSchedule(np.array([500.0]), np.array([[1.0, 60, 10]]))},
    }
    return {field: value, **extra.get(field, {})}


def _typed(kind, x):
    return {
        "int": int(x),
        "float": float(x),
        "np.float32": np.float32(x),
        "np.float64": np.float64(x),
        "0-d array": np.asarray(x),
        "np.int64": np.int64(x),
        "jnp": jax.numpy.asarray(x),
    }[kind]


@settings(max_examples=60, deadline=None)
@given(
    st.sampled_from(SCALARS),
    st.lists(
        st.sampled_from(["int", "float", "np.float32", "np.float64", "0-d array", "np.int64", "jnp"]),
        min_size=2,
        max_size=4,
    ),
)
def test_a_number_of_any_real_type_gives_one_program(field, kinds):
    value = {"x_goal": 0.0, "x_wall": 0.0, "x_wall_after": 0.0, "switch_time": 1.0, "rls_forgetting": 1.0}
    x = value.get(field, 2.0)  # exact in every type; x_*: a wall through the start point (n = +z)
    start = {"wall_normal": (0.0, 0.0, 1.0), "x_wall": 0.0} if field.startswith("x_") else {}
    traces = []

    @jax.jit
    def f(task):
        traces.append(1)
        return jax.tree.leaves(task)

    for kind in kinds:
        f(jf.Task(**{**start, **_with(field, _typed(kind, x))}))
    assert len(traces) == 1, (field, kinds)


NOT_NUMBERS = (True, False, np.bool_(True), "30", "1.0", b"1")


@settings(max_examples=80, deadline=None)
@given(st.sampled_from(SCALARS + VECTORS + STATIC), st.sampled_from(NOT_NUMBERS), st.integers(0, 6))
def test_a_bool_or_a_string_is_refused_in_every_number_field(field, bad, where):
    if field in VECTORS:  # one entry of the vector is no number
        good = list(np.asarray(getattr(jf.Task(), field), dtype=float))
        good[where % len(good)] = bad
        bad = tuple(good)
    with pytest.raises(ValueError, match=rf"Task\.{field} must be"):
        jf.Task(**_with(field, bad))


def test_an_environment_moves_the_wall_not_the_controllers_goal():
    moved = in_environment(jf.Task(), {"x_wall": 0.62, "k_env": 900.0})
    assert (float(moved.x_wall), float(moved.x_goal), float(moved.k_env)) == (0.62, 0.6, 900.0)


# --- the start IK must reach the start point --------------------------------------------------


@pytest.mark.parametrize("arm, point", [("ur5", (1.0, 0.0, 0.1)), ("panda", (0.95, 0.0, 0.3))])
def test_a_start_point_the_start_ik_misses_is_refused(arm, point):
    robot = getattr(jf, arm)()
    assert jf.task._reachable(robot, np.asarray(point))  # inside the loose reach sphere
    with pytest.raises(ValueError, match=r"Task\.start must be a point the arm reaches .* ends \d") as err:
        jf.Task(robot=robot, start=point)
    miss = float(re.search(r"ends ([0-9.e+-]+) m", str(err.value)).group(1))
    # outside the workspace: 20,000 uniform random configurations come no closer than 0.106 m (UR5)
    # and 0.082 m (Panda); the start IK ends 0.093 m (UR5) and 0.72 m (Panda) away in float64
    assert miss > 0.05
    assert "within 1." in str(err.value)  # the arm's reach


@pytest.mark.parametrize("arm", ["puma560", "ur5", "panda"])
def test_start_ik_kinematics_match_fk_and_the_jacobian(arm, x64):
    """The NumPy start check's forward kinematics and Jacobian against jf.fk and jf.jacobian."""
    robot = getattr(jf, arm)()
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, (5, robot.n)):
        T, J = jf.task._tool_and_jacobian(robot, q)
        np.testing.assert_allclose(T, np.asarray(jf.fk(robot, jnp.asarray(q))), atol=1e-12)
        np.testing.assert_allclose(J, np.asarray(jf.jacobian(robot, jnp.asarray(q))), atol=1e-12)


@pytest.mark.parametrize("arm", ["puma560", "ur5", "panda"])
def test_every_preset_start_is_reached_by_the_loops_start_pose(arm):
    robot = getattr(jf, arm)()
    task = jf.Task(robot=robot)
    q0, _ = jf.loop.start_pose(task, jnp.float32)
    p = np.asarray(jf.fk(robot, jnp.stack(q0)))[:3, 3]
    miss = float(np.linalg.norm(p - np.asarray(task.start)))
    assert miss < jf.task.START_TOLERANCE / 100  # measured <= 1.2e-7 m in float32
    assert jf.task.start_miss(robot, task.start) < 1e-6  # NumPy float64: measured <= 4.5e-11 m


def test_a_switch_without_a_time_is_refused():
    for change in (dict(k_env_after=2000.0), dict(x_wall_after=0.62)):
        with pytest.raises(ValueError, match=r"Task\.switch_time must be a finite time >= 0 \(s\) when"):
            jf.Task(**change)  # was accepted: a switch at t = inf, which never happens
        with pytest.raises(ValueError, match=r"Task\.switch_time must be a finite time"):
            jf.Task(switch_time=float("inf"), **change)
        assert float(jf.Task(switch_time=1.0, **change).switch_time) == 1.0


def test_an_outward_normal_that_puts_the_start_inside_the_wall_is_refused():
    # a table 0.1 m below the Panda's tool point; the outward normal +z instead of the pressing -z
    start = jf.task.ROBOT_DEFAULTS["Panda"]["start"]
    with pytest.raises(ValueError, match=r"Task\.x_wall must be >= .* give wall_normal = -m"):
        jf.Task(robot=jf.panda(), wall_normal=(0.0, 0.0, 1.0), x_wall=start[2] - 0.1)
    t = jf.Task(robot=jf.panda(), wall_normal=(0.0, 0.0, -1.0), x_wall=-(start[2] - 0.1))  # as meant
    assert float(t.x_wall) - float(np.dot(t.wall_normal, t.start)) == pytest.approx(0.1)
