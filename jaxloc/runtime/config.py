"""Sweep configuration: TOML files read into frozen dataclasses, strictly checked.

A sweep file has one table per section of its experiment's config dataclass and an
optional `[quick]` table holding the same sections, which override the paper values
for the quick profile. Unknown keys, wrong types and impossible values raise
`ConfigError` with one line that names the problem.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from pathlib import Path


class ConfigError(ValueError):
    """A configuration (file, key or value) that cannot be run."""


def _coerce(value, annotation, where: str):
    origin = typing.get_origin(annotation)
    if origin is tuple:
        (item_type, _) = typing.get_args(annotation)
        if not isinstance(value, list) or not value:
            raise ConfigError(f"{where} must be a non-empty list, got {value!r}")
        return tuple(_coerce(v, item_type, f"{where}[{i}]") for i, v in enumerate(value))
    if annotation is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if annotation in (int, float, str, bool) and type(value) is not annotation:
        raise ConfigError(f"{where} must be {annotation.__name__}, got {value!r}")
    if annotation is float and not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    # The programs hold counts, sizes and seeds as int32.
    if annotation is int and not -(2**31) <= value < 2**31:
        raise ConfigError(f"{where} must fit in 32 bits (|value| < 2**31), got {value!r}")
    return value


def _build(cls, table: dict, prefix: str):
    """Instance of `cls` from a TOML table found at dotted `prefix` ("" = top level)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    where = f"[{prefix}]" if prefix else "the top level"
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(
            f"unknown key {unknown[0]!r} in {where} (known: {', '.join(sorted(names))})"
        )
    values = {}
    for name, value in table.items():
        annotation = hints[name]
        dotted = f"{prefix}.{name}" if prefix else name
        if dataclasses.is_dataclass(annotation):
            if not isinstance(value, dict):
                raise ConfigError(f"[{dotted}] must be a table")
            values[name] = _build(annotation, value, dotted)
        else:
            values[name] = _coerce(value, annotation, dotted)
    try:
        return cls(**values)
    except ConfigError:
        raise
    except ValueError as err:  # a section's own check (its `__post_init__`)
        raise ConfigError(f"{where}: {err}") from None


def merge(base: dict, override: dict) -> dict:
    """`base` with the tables and values of `override` laid over it, table by table."""
    merged = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            merged[key] = merge(base[key], value)
        else:
            merged[key] = value
    return merged


def load(path: Path, cls, quick: bool = False):
    """Read `path` into an instance of the dataclass `cls` (the `[quick]` profile if asked)."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"sweep file {path} is a folder")
    if not path.is_file():
        raise ConfigError(f"sweep file {path} does not exist")
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path} is not valid TOML: {err}") from None
    quick_table = table.pop("quick", {})
    if not isinstance(quick_table, dict):
        raise ConfigError(f"[quick] in {path} must be a table")
    if quick and not quick_table:  # else --quick would silently run the full protocol
        raise ConfigError(f"{path} has no [quick] profile")
    config = _build(cls, table, "")  # first: another sweep's file fails on its own keys
    _build(cls, quick_table, "quick")  # reject unknown keys even when not used
    return _build(cls, merge(table, quick_table), "") if quick else config


def from_dict(cls, table: dict):
    """Inverse of `to_dict` (checked like a sweep file)."""
    return _build(cls, table, "")


def to_dict(config) -> dict:
    """Plain nested dict (for provenance and for checking a resumed run's config)."""
    return dataclasses.asdict(config)


def as_saved(config) -> dict:
    """`to_dict(config)` as a run's config.json reads back (tuples become lists), to compare
    a configuration with a saved run's."""
    return json.loads(json.dumps(to_dict(config)))


def to_toml(table: dict) -> str:
    """A sweep file's text from its nested table (numbers, strings, booleans, lists of
    them): `tomllib.loads(to_toml(t)) == t`."""

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a TOML basic string
        if isinstance(v, list | tuple):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, int | float):
            return repr(v)
        raise ConfigError(f"cannot write {v!r} to a sweep file")

    def section(t: dict, prefix: str) -> list[str]:
        lines = [f"{k} = {value(v)}" for k, v in t.items() if not isinstance(v, dict)]
        if prefix and lines:
            lines.insert(0, f"[{prefix}]")
        for k, v in t.items():
            if isinstance(v, dict):
                lines += ["", *section(v, f"{prefix}.{k}" if prefix else k)]
        return lines

    return "\n".join(section(table, "")).strip() + "\n"


def matches(saved, config) -> bool:
    """Whether `saved` (a run's config.json) is the configuration `config`. A key that the
    file lacks reads as its default: options added later default to what runs did before."""
    if not isinstance(saved, dict):
        return False
    try:
        return as_saved(from_dict(type(config), saved)) == as_saved(config)
    except ConfigError:
        return False


def require(condition: bool, message: str) -> None:
    if not condition:
        raise ConfigError(message)
