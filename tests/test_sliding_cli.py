"""The command line's sliding flags (``--surface``, ``--friction``, ``--path`` ...): bad values exit 2
with one stderr line naming the flag, and the part and path they build have the geometry the
help text promises (checked against hand-derived points, no simulation)."""

import argparse
import math

import numpy as np
import pytest

from jaxforce import cli
from jaxforce.cli import main

SIM = ["simulate", "--m", "1", "--b", "60", "--k", "10"]


def run_main(argv, capsys):
    try:
        status = main(argv)
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    return status, out, err


BAD = [
    ([*SIM, "--radius", "0.2"], "argument --radius: only with --surface"),
    ([*SIM, "--surface", "sphere", "--radius", "0"], "argument --radius: must be > 0"),
    ([*SIM, "--surface", "sphere", "--radius", "nan"], "argument --radius"),
    ([*SIM, "--surface", "plane", "--radius", "0.2"], "argument --radius: only with"),
    ([*SIM, "--surface", "sphere", "--axis", "0", "0", "1"], "argument --axis: only with"),
    ([*SIM, "--surface", "cylinder", "--axis", "1", "0", "0"], "argument --axis: must not be the zero"),
    ([*SIM, "--surface", "torus"], "argument --surface"),
    ([*SIM, "--friction", "-0.1"], "argument --friction: must be >= 0"),
    ([*SIM, "--slip-velocity", "0.01"], "argument --slip-velocity: only with --friction"),
    ([*SIM, "--friction", "0.3", "--slip-velocity", "0"], "argument --slip-velocity: must be > 0"),
    ([*SIM, "--speed", "0.1"], "argument --speed: only with --path"),
    ([*SIM, "--settle", "0.1"], "argument --settle: only with --path"),
    ([*SIM, "--path", "spiral"], "argument --path"),
    ([*SIM, "--path", "arc"], "argument --path: 'arc' needs a curved --surface"),
    ([*SIM, "--path", "line", "--speed", "0"], "argument --speed: must be > 0"),
    ([*SIM, "--path", "line", "--accel", "-1"], "argument --accel: must be > 0"),
    ([*SIM, "--path", "line", "--length", "inf"], "argument --length: must be a finite number"),
    ([*SIM, "--path", "line", "--settle", "-0.5"], "argument --settle: must be >= 0"),
    ([*SIM, "--path", "line", "--direction", "2", "0", "0"], "argument --direction: must not be the zero"),
    (["tune", "--objective", "fastest"], "argument --objective"),
]


@pytest.mark.parametrize("argv, needle", BAD, ids=[" ".join(a[7:]) for a, _ in BAD])
def test_bad_sliding_flag_exits_2_with_one_line_naming_it(argv, needle, capsys):
    status, out, err = run_main(argv, capsys)
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err


def _options(argv):
    """Returns the Task fields the sliding flags of ``jaxforce simulate ARGV`` set."""
    import jaxforce as jf

    args = cli.build_parser().parse_args([*SIM, *argv])
    return cli._sliding_options(args, jf.Task())


def _rotate(v, axis, angle):
    """Rodrigues' rotation of v about the unit axis by angle (right hand)."""
    v, a = np.asarray(v, float), np.asarray(axis, float)
    return v * math.cos(angle) + np.cross(a, v) * math.sin(angle) + a * (a @ v) * (1 - math.cos(angle))


CONTACT = np.array([0.6, -0.1501, 0.0])  # the PUMA's wall point in front of its start


def test_no_sliding_flag_leaves_the_task_as_today():
    assert _options([]) == {}


@pytest.mark.parametrize("surface, inside", [("sphere", False), ("bowl", True)])
def test_an_arc_on_a_sphere_ends_on_it_at_the_path_length_along_direction(surface, inside):
    # --direction 0 1 1 at the contact (normal +x): the great circle through (0, 1, 1)/√2
    o = _options(["--surface", surface, "--radius", "0.3", "--path", "arc", "--direction", "0", "1", "1"])
    s, p = o["surface"], o["path"]
    centre = CONTACT + (-0.3 if inside else 0.3) * np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(s.center, float), centre, atol=1e-12)
    assert float(s.radius) == 0.3 and s.inside is inside
    end = np.asarray(p.center, float) + _rotate(CONTACT - centre, p.axis, float(p.angle))
    assert np.linalg.norm(end - centre) == pytest.approx(0.3, abs=1e-12)  # on the sphere
    assert float(p.angle) * 0.3 == pytest.approx(cli.PATH_LENGTH)  # arc length = --length
    start_velocity = np.cross(np.asarray(p.axis, float), CONTACT - centre)
    np.testing.assert_allclose(
        start_velocity / np.linalg.norm(start_velocity), [0, 2**-0.5, 2**-0.5], atol=1e-12
    )
    assert float(p.speed) == cli.SPEED and float(p.accel) == cli.ACCEL and o["settle"] == cli.SETTLE


def test_an_arc_round_a_cylinder_turns_about_its_axis_towards_direction():
    o = _options(
        ["--surface", "cylinder", "--path", "arc", "--direction", "0", "0", "-1", "--length", "0.05"]
    )
    s, p = o["surface"], o["path"]
    np.testing.assert_allclose(np.abs(np.asarray(s.axis, float)), [0, 1, 0], atol=1e-12)  # z × x = y
    np.testing.assert_allclose(np.asarray(s.point, float), CONTACT + [cli.RADIUS, 0, 0], atol=1e-12)
    start_velocity = np.cross(np.asarray(p.axis, float), CONTACT - np.asarray(p.center, float))
    assert start_velocity[2] < 0 and abs(start_velocity[0]) < 1e-12  # downwards, tangent
    assert float(p.angle) == pytest.approx(0.05 / cli.RADIUS)


def test_a_line_on_a_ball_ends_on_the_ball_and_on_a_plane_at_length():
    ball = _options(["--surface", "sphere", "--path", "line", "--friction", "0.3"])
    end = np.asarray(ball["path"].end, float)
    assert np.linalg.norm(end - np.asarray(ball["surface"].center, float)) == pytest.approx(
        cli.RADIUS, abs=1e-12
    )
    assert end[1] > CONTACT[1] and float(ball["friction"].mu) == 0.3
    assert float(ball["friction"].v_s) == cli.SLIP_VELOCITY
    flat = _options(["--path", "line", "--direction", "1", "1", "0", "--length", "0.08"])
    assert "surface" not in flat  # the plain wall
    np.testing.assert_allclose(np.asarray(flat["path"].end, float), CONTACT + [0, 0.08, 0], atol=1e-12)


def test_the_sliding_flags_are_documented_in_the_help():
    text = cli.build_parser()._subparsers._group_actions[0].choices["tune"].format_help()  # type: ignore[union-attr]
    for flag in ("--surface", "--friction", "--path", "--objective", "--settle"):
        assert flag in text
    assert isinstance(cli.build_parser(), argparse.ArgumentParser)


@pytest.mark.parametrize(
    "message, flag",
    [
        ("Task.surface.radius must be a finite number > 0 (m), got -1.0", "--radius"),
        ("Task.friction.v_s must be a finite number > 0 (m/s), got 0.0", "--slip-velocity"),
        ("Task.path.speed must be a finite number > 0 (m/s), got 0.0", "--speed"),
        ("Task.path must stay within the arm's reach, got a point 1.2 m from its base", "--path"),
        ("Task.k_env must be >= 0, got -1", "--k-env"),
    ],
)
def test_a_library_message_about_a_sliding_field_names_its_flag(message, flag):
    assert cli._usage_message(message) == f"argument {flag}: {message}"


def test_tune_json_of_a_sliding_task_minimises_the_sliding_objective(capsys):
    """Slow tier: compiles the sliding loop (swarm and single run)."""
    import json

    argv = ["tune", "--surface", "sphere", "--friction", "0.3", "--path", "arc", "--settle", "0.2"]
    argv += ["--duration", "1.0", "--particles", "8", "--iters", "1", "--json", "--quiet", "--no-cache"]
    status, out, err = run_main(argv, capsys)
    assert status == 0, err
    info = json.loads(out)
    assert info["objective"] == "sliding" and set(info["sliding"]) == set(cli.SLIDE_UNITS)
    assert 0.0 <= info["sliding"]["slide_rms_force_error"] <= info["sliding"]["slide_max_force_error"]
