"""export: tuned values written as ros2_control / franka_ros parameter YAML, every number read back."""

import math

import numpy as np
import pytest

import jaxforce as jf
from jaxforce.export import export

yaml = pytest.importorskip("yaml")

PARAMS = (1.7, 23.4, 56.7)  # m (kg), b (N s/m), k (N/m)
PANDA = jf.Task(robot=jf.panda(), f_desired=12.0)  # presses down: wall normal (0, 0, -1)


def test_ros2_admittance_round_trips_mass_damping_ratio_stiffness_and_the_axis(tmp_path):
    path = tmp_path / "admittance.yaml"
    tree = export(PARAMS, PANDA, "ros2-admittance", path)
    read = yaml.safe_load(path.read_text())
    assert read == tree
    p = read["admittance_controller"]["ros__parameters"]
    a = p["admittance"]
    m, b, k = PARAMS
    assert a["selected_axes"] == [False, False, True, False, False, False]  # z: the normal's axis
    assert a["mass"] == [m] * 6 and a["stiffness"] == [k] * 6 and a["joint_damping"] == 0.0
    # the controller's own rule D = ζ · 2 √(M S) gives b back
    zeta = a["damping_ratio"][2]
    assert zeta == pytest.approx(b / (2 * math.sqrt(m * k)), rel=1e-15)
    assert zeta * 2 * math.sqrt(a["mass"][2] * a["stiffness"][2]) == pytest.approx(b, rel=1e-15)
    assert p["ft_sensor"]["filter_coefficient"] == 1.0  # no low-pass in the loop: y = u
    assert read["controller_manager"]["ros__parameters"]["update_rate"] == 1000  # 1 / dt
    text = path.read_text()
    assert "-12 N along the control frame's z" in text  # f_d along n = −z


def test_the_paper_wall_maps_to_x_and_an_oblique_normal_needs_an_axis():
    puma = jf.Task()
    sel = export(PARAMS, puma, "ros2-admittance")["admittance_controller"]["ros__parameters"]["admittance"]
    assert sel["selected_axes"] == [True] + [False] * 5
    oblique = jf.Task(wall_normal=(0.6, 0.8, 0.0))
    with pytest.raises(ValueError, match="not a base axis: give axis="):
        export(PARAMS, oblique, "ros2-admittance")
    tree = export(PARAMS, oblique, "ros2-admittance", axis="y")
    assert tree["admittance_controller"]["ros__parameters"]["admittance"]["selected_axes"][1] is True


def test_franka_files_round_trip_their_numbers(tmp_path):
    path = tmp_path / "impedance.yaml"
    export(PARAMS, PANDA, "franka-impedance", path)
    read = yaml.safe_load(path.read_text())
    assert read == {"translational_stiffness": 56.7, "rotational_stiffness": 10.0, "nullspace_stiffness": 0.5}
    assert "dynparam load /cartesian_impedance_example_controller/" in path.read_text()
    path = tmp_path / "force.yaml"
    export(PARAMS, PANDA, "franka-force", path, gains={"k_p": 0.25, "k_i": 1.5})
    read = yaml.safe_load(path.read_text())
    assert read["desired_mass"] * 9.81 == pytest.approx(12.0, rel=1e-15)  # f_d = desired_mass · g
    assert (read["k_p"], read["k_i"]) == (0.25, 1.5)


def test_a_result_exports_its_tuned_values():
    result = jf.TuneResult(np.array(PARAMS), 0.0, 0.0, None, None)
    assert export(result, PANDA, "franka-impedance") == export(PARAMS, PANDA, "franka-impedance")
    assert export(dict(zip("mbk", PARAMS)), PANDA, "franka-impedance") == export(
        PARAMS, PANDA, "franka-impedance"
    )
    named = jf.SpaceResult(np.array([1.0]), 0.0, 0.0, None, None, {"ramp_slope": 1.0})
    with pytest.raises(ValueError, match=r"does not search \['m', 'b', 'k'\]"):
        export(named, PANDA, "ros2-admittance")


@pytest.mark.parametrize(
    "params, task, fmt, options, match",
    [
        (PARAMS, PANDA, "ros3", {}, "format must be one of"),
        ((1.0, 2.0, 0.0), PANDA, "ros2-admittance", {}, "damping_ratio"),
        ((0.0, 2.0, 1.0), PANDA, "ros2-admittance", {}, "m > 0"),
        ((1.0, 2.0, 500.0), PANDA, "franka-impedance", {}, r"translational_stiffness must be in \[0, 400\]"),
        (PARAMS, jf.Task(robot=jf.panda()), "franka-force", {"gains": {"k_p": 0, "k_i": 0}}, "desired_mass"),
        (PARAMS, jf.Task(), "franka-force", {"gains": {"k_p": 0, "k_i": 0}}, "wall_normal"),
        (PARAMS, PANDA, "franka-force", {}, "gains must be"),
        (PARAMS, PANDA, "ros2-admittance", {"axis": "rx"}, "axis must be one of"),
        (PARAMS, jf.Task(dt=3e-3), "ros2-admittance", {}, "update_rate"),
        ((0.1, 1000.0, 1.0), PANDA, "ros2-admittance", {}, "semi-implicit Euler"),
    ],
)
def test_values_the_controller_refuses_raise_naming_the_parameter(params, task, fmt, options, match):
    with pytest.raises(ValueError, match=match):
        export(params, task, fmt, **options)


def test_the_euler_step_of_ros2s_filter_has_the_hand_derived_spectral_radius():
    from jaxforce.export import euler_spectral_radius

    # k = 0: the step matrix is triangular, eigenvalues 1 and 1 − b·dt/m
    assert euler_spectral_radius(0.1, 1000.0, 0.0, 1e-3) == pytest.approx(9.0, rel=1e-12)
    assert euler_spectral_radius(1.0, 10.0, 0.0, 1e-3) == pytest.approx(1.0, rel=1e-12)
    # b = 0: a lossless oscillator, det = 1 and complex eigenvalues for k·dt²/m < 4: radius 1
    assert euler_spectral_radius(1.0, 0.0, 100.0, 1e-3) == pytest.approx(1.0, rel=1e-9)
