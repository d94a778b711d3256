"""``jaxforce simulate/tune --robot``: every preset runs from the command line, bad walls exit 2."""

import json

import pytest

from jaxforce.cli import main


def _run(argv, capsys):
    try:
        status = main(argv)
    except SystemExit as e:
        status = e.code
    out, err = capsys.readouterr()
    return status, out, err


def test_simulate_ur5_prints_a_settled_run(capsys):
    status, out, _ = _run(
        [
            "simulate",
            "--robot",
            "ur5",
            "--m",
            "0.5",
            "--b",
            "30",
            "--k",
            "50",
            "--duration",
            "0.6",
            "--json",
            "--quiet",
        ],
        capsys,
    )
    info = json.loads(out)
    assert status == 0 and info["robot"] == "ur5" and info["failed"] is False
    # the 0.1 m gap is closed at 0.125 s: the tool is in contact and pushing
    assert info["metrics"]["contact_time"] < 0.2 and info["metrics"]["peak_force"] > 10.0


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "--robot", "kuka", "--m", "1", "--b", "1", "--k", "1"], "--robot"),
        (["simulate", "--wall-normal", "0", "0", "0", "--m", "1", "--b", "1", "--k", "1"], "--wall-normal"),
        (["tune", "--wall-normal", "1", "0"], "--wall-normal"),
    ],
)
def test_bad_robot_or_wall_exits_2_naming_it(argv, needle, capsys):
    status, _, err = _run(argv, capsys)
    assert status == 2 and needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
