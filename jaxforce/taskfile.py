"""Tasks and search spaces read from JSON (or TOML) files: a file's keys are ``Task``'s own names.

A task file is an object whose keys are ``Task`` fields and flat names (``"k_env"``,
``"duration"``, ``"f_desired"``, ``"start"``, ...), with three kinds of value beyond numbers and
lists of numbers:

- ``"robot"`` (and ``"plant"``): a preset name (``"puma560"``, ``"ur5"``, ``"panda"``), a URDF path
  (a string ending in ``.urdf``, relative to the file's folder), or ``{"urdf": PATH, "base_link":
  ..., "tip_link": ...}``;
- a sub-config (``"wall"``, ``"sensor"``, ``"switch"``, ``"adapter"``, ``"admittance"``,
  ``"force_pi"``): an object with a ``"type"``
  key naming a class of ``CONFIGS`` and that class's fields (``{"type": "Sensor", "noise_std":
  0.2, "noise_key": 0, "delay": 2}``); objects nest (an Adapter's ``"schedule"`` is a
  ``{"type": "GainSchedule", "k_grid": [...], "params": [[m, b, k], ...]}``);
- ``"noise_key"``: an integer seed, read as ``jax.random.key(seed)``.

A space file is an object ``{"m": [0.1, 1000], "ramp_slope": [0.2, 2.0, "linear"], "k_env":
{"lower": 100, "upper": 5000, "scale": "log"}, "fixed": {"b": 20}}``: entries in the file's order
(``jf.Space``'s keyword form).

Anything wrong in a file (a key ``Task`` does not have, a repeated key, a value it refuses, a
``"type"`` outside ``CONFIGS``) raises ValueError naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from jaxforce.adapt import GainSchedule
from jaxforce.robot import Robot, panda, puma560, ur5
from jaxforce.space import Entry, Space
from jaxforce.task import FLAT, Adapter, Admittance, ForcePI, Sensor, Switch, Task, Wall

# The config classes a file may name in "type" (adding one is one line here).
CONFIGS: dict[str, type] = {
    "Wall": Wall,
    "Sensor": Sensor,
    "Switch": Switch,
    "Adapter": Adapter,
    "Admittance": Admittance,
    "ForcePI": ForcePI,
    "GainSchedule": GainSchedule,
}
ROBOTS = {"puma560": puma560, "ur5": ur5, "panda": panda}
SUFFIXES = (".json", ".toml")


def load_task(path: str | Path) -> Task:
    """Returns the ``Task`` of a JSON or TOML task file (ValueError naming the file and key)."""
    path = Path(path)
    return task_from_dict(_read(path), base=path.parent, source=str(path))


def load_space(path: str | Path) -> Space:
    """Returns the ``Space`` of a JSON or TOML space file (ValueError naming the file and key)."""
    path = Path(path)
    return space_from_dict(_read(path), source=str(path))


def task_from_dict(data: Any, base: Path | None = None, source: str = "task") -> Task:
    """Returns the ``Task`` that a parsed task file's object describes (see the module docstring)."""
    if not isinstance(data, dict):
        raise ValueError(
            f"{source}: a task file must hold an object of Task fields, got {type(data).__name__}"
        )
    fields = {f.name for f in dataclasses.fields(Task)}
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in fields and key not in FLAT:
            raise ValueError(
                f"{source}: key {key!r} is no Task field (allowed: {sorted(fields | set(FLAT))})"
            )
        kwargs[key] = _value(key, value, base or Path("."), source)
    try:
        return Task(**kwargs)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: {e}") from None


def space_from_dict(data: Any, source: str = "space") -> Space:
    """Returns the ``Space`` that a parsed space file's object describes (see the module docstring)."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: a space file must hold an object of entries, got {type(data).__name__}")
    entries, fixed = [], data.get("fixed")
    if fixed is not None and not isinstance(fixed, dict):
        raise ValueError(f"{source}: key 'fixed' must be an object of impedance values, got {fixed!r}")
    try:
        for name, spec in data.items():
            if name == "fixed":
                continue
            if isinstance(spec, dict):
                unknown = set(spec) - {"lower", "upper", "scale"}
                if unknown or not {"lower", "upper"} <= set(spec):
                    raise ValueError(
                        f"Space entry {name!r} must have 'lower', 'upper' and optionally 'scale', "
                        f"got {sorted(spec)}"
                    )
                entries.append(Entry(name, spec["lower"], spec["upper"], spec.get("scale", "log")))
            elif isinstance(spec, list) and len(spec) in (2, 3):
                entries.append(Entry(name, *spec))
            else:
                raise ValueError(
                    f"Space entry {name!r} must be [lower, upper], [lower, upper, scale] or an "
                    f"object, got {spec!r}"
                )
        return Space(*entries, fixed=fixed)
    except ValueError as e:
        raise ValueError(f"{source}: {e}") from None


def _read(path: Path) -> Any:
    if path.suffix not in SUFFIXES:
        raise ValueError(f"{path}: a task or space file must end in {' or '.join(SUFFIXES)}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"{path}: cannot be read ({e.strerror or e})") from None
    if path.suffix == ".toml":
        if sys.version_info < (3, 11):
            raise ValueError(f"{path}: TOML files need Python >= 3.11 (tomllib); use JSON")
        import tomllib

        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{path}: not valid TOML: {e}") from None
    try:
        return json.loads(text, object_pairs_hook=_unique(path))
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None


def _unique(path: Path):
    def pairs(items: list[tuple[str, Any]]) -> dict:
        keys = [k for k, _ in items]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise ValueError(f"{path}: key {repeated[0]!r} is given more than once")
        return dict(items)

    return pairs


def _value(key: str, value: Any, base: Path, source: str) -> Any:
    """Returns a file's value for ``key`` as ``Task`` takes it."""
    if key in ("robot", "plant"):
        return _robot(key, value, base, source)
    if key == "noise_key":
        return _key(key, value, source)
    if isinstance(value, dict):
        return _config(key, value, base, source)
    if isinstance(value, list):
        return tuple(value)
    return value


def _robot(key: str, value: Any, base: Path, source: str) -> Robot | None:
    from jaxforce.urdf import from_urdf

    if value is None and key == "plant":
        return None
    if isinstance(value, str) and not value.endswith(".urdf"):
        if value not in ROBOTS:
            raise ValueError(
                f"{source}: key {key!r} must be one of {tuple(ROBOTS)} or a .urdf path, got {value!r}"
            )
        return ROBOTS[value]()
    if isinstance(value, str):
        value = {"urdf": value}
    if not isinstance(value, dict) or "urdf" not in value or set(value) - {"urdf", "base_link", "tip_link"}:
        raise ValueError(
            f"{source}: key {key!r} must be a preset name, a .urdf path or {{'urdf': PATH, 'base_link': "
            f"..., 'tip_link': ...}}, got {value!r}"
        )
    urdf = Path(value["urdf"])
    urdf = urdf if urdf.is_absolute() else base / urdf
    try:
        return from_urdf(urdf, value.get("base_link"), value.get("tip_link"))
    except (ValueError, OSError) as e:
        raise ValueError(f"{source}: key {key!r}: {e}") from None


def _key(key: str, value: Any, source: str) -> Any:
    import jax

    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(
            f"{source}: key {key!r} must be an integer seed >= 0 (jax.random.key(seed)), got {value!r}"
        )
    return jax.random.key(value)


def _config(key: str, value: dict, base: Path, source: str) -> Any:
    """Returns the config object of a ``{"type": NAME, field: value, ...}`` object."""
    name = value.get("type")
    if name not in CONFIGS:
        raise ValueError(f"{source}: key {key!r}: 'type' must be one of {tuple(CONFIGS)}, got {name!r}")
    cls = CONFIGS[name]
    names = cls._fields if hasattr(cls, "_fields") else [f.name for f in dataclasses.fields(cls)]
    unknown = set(value) - {"type"} - set(names)
    if unknown:
        raise ValueError(
            f"{source}: key {key!r}: {name} has no field {sorted(unknown)[0]!r} (fields: {list(names)})"
        )
    fields = {k: _value(k, v, base, source) for k, v in value.items() if k != "type"}
    if cls is GainSchedule:
        import numpy as np

        fields = {k: np.asarray(v, dtype=float) for k, v in fields.items()}
    try:
        return cls(**fields)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: key {key!r}: {e}") from None
