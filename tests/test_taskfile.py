"""taskfile: Tasks and Spaces from JSON/TOML files; bad files raise ValueError naming the key."""

import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxforce as jf
from jaxforce import taskfile
from jaxforce.adapt import GainSchedule

URDF = Path(__file__).parent / "data" / "urdf"


def write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def test_a_task_file_gives_the_task_its_keys_name(tmp_path):
    path = write(
        tmp_path,
        "task.json",
        {
            "robot": "ur5",
            "k_env": 2000,
            "duration": 0.5,
            "ramp_slope": 0.4,
            "start": [0.487, 0.109, 0.432],
            "sensor": {"type": "Sensor", "noise_std": 0.1, "noise_key": 3, "delay": 2},
            "switch": {"type": "Switch", "time": 0.3, "k_env_after": 5000},
        },
    )
    task = taskfile.load_task(path)
    expected = jf.Task(
        robot=jf.ur5(),
        k_env=2000.0,
        duration=0.5,
        ramp_slope=0.4,
        start=(0.487, 0.109, 0.432),
        sensor=jf.Sensor(noise_std=0.1, noise_key=jax.random.key(3), delay=2),
        switch=jf.Switch(time=0.3, k_env_after=5000.0),
    )
    assert task.robot.name == "UR5" and task.duration == 0.5 and task.sensor_delay == 2
    for name in ("k_env", "ramp_slope", "x_wall", "x_goal", "force_noise_std", "switch_time", "k_env_after"):
        assert getattr(task, name) == getattr(expected, name), name
    np.testing.assert_array_equal(np.asarray(task.start), np.asarray(expected.start))
    np.testing.assert_array_equal(
        jax.random.key_data(task.noise_key), jax.random.key_data(expected.noise_key)
    )


def test_a_urdf_robot_is_read_relative_to_the_file_and_an_adapter_nests_its_schedule(tmp_path):
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "z1.urdf").write_text((URDF / "z1.urdf").read_text())
    path = write(tmp_path, "z1.json", {"robot": {"urdf": "arms/z1.urdf", "tip_link": "gripperStator"}})
    task = taskfile.load_task(path)
    assert task.robot.n == jf.from_urdf(URDF / "z1.urdf", tip_link="gripperStator").n
    schedule = {"type": "GainSchedule", "k_grid": [500, 2000], "params": [[1, 10, 1], [2, 20, 2]]}
    path = write(
        tmp_path, "a.json", {"adapter": {"type": "Adapter", "schedule": schedule, "retune_ratio": 1.5}}
    )
    task = taskfile.load_task(path)
    assert isinstance(task.schedule, GainSchedule) and task.retune_ratio == 1.5
    np.testing.assert_array_equal(np.asarray(task.schedule.params), [[1, 10, 1], [2, 20, 2]])


@pytest.mark.skipif(sys.version_info < (3, 11), reason="tomllib is Python 3.11's")
def test_a_toml_task_and_space_read_as_their_json(tmp_path):
    task = taskfile.load_task(
        write(tmp_path, "t.toml", 'k_env = 2000.0\nduration = 0.5\n[wall]\ntype = "Wall"\n')
    )
    assert task.k_env == jf.Task(k_env=2000.0).k_env and task.duration == 0.5
    toml = 'm = [0.1, 1000.0]\nramp_slope = [0.2, 2.0, "linear"]\n[fixed]\nb = 20.0\nk = 5.0\n'
    as_json = {"m": [0.1, 1000.0], "ramp_slope": [0.2, 2.0, "linear"], "fixed": {"b": 20.0, "k": 5.0}}
    assert taskfile.load_space(write(tmp_path, "s.toml", toml)) == taskfile.load_space(
        write(tmp_path, "s.json", as_json)
    )


def test_a_space_file_keeps_its_order_scales_and_fixed_values(tmp_path):
    data = {
        "ramp_slope": [0.2, 2.0, "linear"],
        "k": {"lower": 0.1, "upper": 1000},
        "k_env": {"lower": 100, "upper": 5000, "scale": "log"},
        "fixed": {"m": 1.0, "b": 20},
    }
    space = taskfile.load_space(write(tmp_path, "space.json", data))
    assert space == jf.Space(
        ramp_slope=(0.2, 2.0, "linear"), k=(0.1, 1000.0), k_env=(100.0, 5000.0), fixed={"m": 1.0, "b": 20.0}
    )
    assert space.names == ("ramp_slope", "k", "k_env") and space.scales == ("linear", "log", "log")


BAD_TASKS = [
    ('{"k_env": -1}', "Task.k_env"),
    ('{"stiffness": 1}', "key 'stiffness' is no Task field"),
    ('{"k_env": 1, "k_env": 2}', "key 'k_env' is given more than once"),
    ('{"robot": "kuka"}', "key 'robot' must be one of"),
    ('{"robot": "missing.urdf"}', "key 'robot'"),
    ('{"sensor": {"type": "Camera"}}', "key 'sensor': 'type' must be one of"),
    ('{"sensor": {"noise_std": 1}}', "key 'sensor': 'type' must be one of"),
    ('{"sensor": {"type": "Sensor", "gain": 1}}', "Sensor has no field 'gain'"),
    ('{"noise_key": -1, "force_noise_std": 1}', "key 'noise_key' must be an integer seed"),
    ('{"duration": "2"}', "Task.duration"),
    ("[1, 2]", "must hold an object"),
    ('{"k_env": ', "not valid JSON"),
]


@pytest.mark.parametrize("text, match", BAD_TASKS, ids=[t for t, _ in BAD_TASKS])
def test_a_bad_task_file_raises_naming_the_file_and_key(tmp_path, text, match):
    path = write(tmp_path, "bad.json", text)
    with pytest.raises(ValueError, match=match) as e:
        taskfile.load_task(path)
    assert str(path) in str(e.value)


BAD_SPACES = [
    ('{"m": [0.1]}', "Space entry 'm' must be"),
    ('{"m": {"lower": 0.1}}', "Space entry 'm' must have 'lower', 'upper'"),
    ('{"dt": [1e-4, 1e-3], "fixed": {"m": 1, "b": 1, "k": 1}}', "static"),
    ('{"m": [0.1, 10]}', "fixed must give"),
    ('{"m": [0.1, 10], "fixed": [1, 2]}', "key 'fixed'"),
]


@pytest.mark.parametrize("text, match", BAD_SPACES, ids=[t for t, _ in BAD_SPACES])
def test_a_bad_space_file_raises_naming_the_entry(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        taskfile.load_space(write(tmp_path, "bad.json", text))


def test_a_file_that_is_neither_json_nor_toml_is_refused(tmp_path):
    with pytest.raises(ValueError, match="must end in .json or .toml"):
        taskfile.load_task(write(tmp_path, "task.yaml", "k_env: 1"))


def test_adding_a_config_class_is_one_registry_entry(tmp_path, monkeypatch):
    monkeypatch.setitem(taskfile.CONFIGS, "Wall2", jf.Wall)
    task = taskfile.load_task(
        write(tmp_path, "t.json", {"wall": {"type": "Wall2", "offset": 0.62, "k_env": 800}})
    )
    assert task.x_wall == 0.62 and task.k_env == 800.0
