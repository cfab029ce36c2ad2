"""Dataclass configs <-> plain dicts (JSON), with errors that name the offending key."""

import dataclasses
import difflib
import math
import types
import typing

from rlmpc_sumo.errors import ConfigError


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(cls, data: dict, where: str = "config"):
    """Rebuild dataclass `cls` from `data` (nested dataclasses and tuples included).

    A key missing from `data` takes the field's default, unless the class lists it in
    ``LEGACY_VALUES``: the value that reproduces how configs saved before the field existed
    behaved (a changed behaviour behind a new field must not change old runs). A key the class
    lists in ``RETIRED_KEYS`` (a removed field no live behaviour read) is dropped."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    retired = getattr(cls, "RETIRED_KEYS", ())
    data = {name: value for name, value in data.items() if name not in retired}
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; {_suggest(unknown, cls)}")
    legacy = getattr(cls, "LEGACY_VALUES", {})
    values = {name: value for name, value in legacy.items() if name not in data}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            value = from_dict(hint, value, _key(where, name))
        else:
            check_type(hint, value, _key(where, name))
            if typing.get_origin(hint) is tuple and isinstance(value, list):
                value = tuple(value)
        values[name] = value
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _suggest(unknown: list[str], cls) -> str:
    """'did you mean lr?' for keys close to a field of `cls`; else the fields' names."""
    names = [f.name for f in dataclasses.fields(cls)]
    close = {k: m[0] for k in unknown if (m := difflib.get_close_matches(k, names, n=1))}
    if not close:
        return f"{cls.__name__} keys: {', '.join(names)}"
    if list(close) == unknown and len(unknown) == 1:
        return f"did you mean {close[unknown[0]]}?"
    return "did you mean " + ", ".join(f"{m} for {k}" for k, m in close.items()) + "?"


def _key(where: str, name: str) -> str:
    """'file.toml: env.scenario': the source, then the dotted key inside it."""
    return f"{where}.{name}" if ": " in where else f"{where}: {name}"


def _type_name(hint) -> str:
    names = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _matches(hint, value) -> bool:
    """Whether `value` (from JSON / TOML) fits the field type `hint`; unknown types pass."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_matches(a, value) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        return ok and not math.isnan(value)
    if hint is str:
        return isinstance(value, str)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(args[0], v) for v in value)
        return len(value) == len(args) and all(map(_matches, args, value))
    if hint is dict or origin is dict:
        return isinstance(value, dict)
    return True


def check_type(hint, value, where: str) -> None:
    """ConfigError naming the key if `value` does not fit the field type `hint`."""
    if _matches(hint, value):
        return
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        want = (
            f"a list of {_type_name(args[0])}s"
            if len(args) == 2 and args[1] is Ellipsis
            else f"a list of {len(args)} values ({', '.join(map(_type_name, args))})"
        )
    elif origin in (typing.Union, types.UnionType):
        want = " or ".join("nothing" if a is type(None) else _type_name(a) for a in args)
    else:
        want = _type_name(hint)
    raise ConfigError(f"{where}: expected {want}, got {value!r} ({type(value).__name__})")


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
    return from_dict(type(cfg), merge(to_dict(cfg), overrides), where)


def with_env_of(env_cfg, path):
    """A copy of EnvConfig `env_cfg` with the ``[train.env]`` table of the reproduce TOML at
    `path` (for scripts that run an env "as in" a reproduction config)."""
    return with_overrides(env_cfg, load_toml(path).get("train", {}).get("env", {}), str(path))


def merge(base: dict, new: dict) -> dict:
    """`base` with the (nested) keys of `new` replaced; neither is changed."""
    out = dict(base)
    for key, value in new.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def changed_leaves(old: dict, new: dict, prefix: str = "") -> list[tuple[str, object, object]]:
    """(dotted key, old value, new value) for every leaf that differs between two nested dicts."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_leaves(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append((f"{prefix}{key}", a, b))
    return out


def differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """'key: old -> new' for every leaf that differs between two nested dicts."""
    return [f"{key}: {a!r} -> {b!r}" for key, a, b in changed_leaves(old, new, prefix)]
