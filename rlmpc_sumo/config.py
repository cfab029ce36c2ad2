"""Dataclass configs <-> plain dicts (JSON), with errors that name the offending key."""

import dataclasses
import typing

from rlmpc_sumo.errors import ConfigError


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls, data: dict, where: str = "config"):
    """Rebuild dataclass `cls` from `data` (nested dataclasses and tuples included).

    A key missing from `data` takes the field's default, unless the class lists it in
    ``LEGACY_VALUES``: the value that reproduces how configs saved before the field existed
    behaved (a changed behaviour behind a new field must not change old runs)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}")
    legacy = getattr(cls, "LEGACY_VALUES", {})
    values = {name: value for name, value in legacy.items() if name not in data}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            value = from_dict(hint, value, f"{where}.{name}")
        elif typing.get_origin(hint) is tuple and isinstance(value, list):
            value = tuple(value)
        values[name] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_toml(path) -> dict:
    """A TOML config file as a dict; a missing or malformed file is a ConfigError."""
    import tomllib
    from pathlib import Path

    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None


def with_overrides(cfg, overrides: dict, where: str = "config"):
    """A copy of dataclass `cfg` with the (nested) keys of `overrides` replaced; unknown keys
    and bad values are a ConfigError that names them (`where` says where they came from)."""
    return from_dict(type(cfg), _merge(to_dict(cfg), overrides), where)


def _merge(base: dict, new: dict) -> dict:
    out = dict(base)
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """'key: old -> new' for every leaf that differs between two nested dicts."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out
