"""One config path for every command that runs something (cli.py).

A command starts from a base config (a preset's, a checkpoint's, or the dataclass defaults)
and lays over it, each layer winning over the ones before:

  1. ``--config FILE.toml``: a TOML file of the config's keys (tables for nested configs);
  2. the command's own options (--episodes, --seed, --scenario, ...): shorthands of config
     keys, one table per config class in cli.py (TRAIN_OPTIONS, ...); only options typed on the
     command line count, so a file's value is not replaced by an option's default;
  3. ``--set KEY=VALUE`` (repeatable): a dotted key of the config and a TOML value
     (``--set dqn.lr=1e-4``, ``--set env.observation.time_to_cross=false``,
     ``--set 'train.eval_fixed_actions=["take_way"]'``); a value that is not TOML is a string
     (``--set env.scenario=double``).

An unknown key or a bad value is a ConfigError that names it (cli.main: one line, exit 2).
"""

import dataclasses
import difflib
import tomllib
import typing
from pathlib import Path

import click

from rlmpc_sumo.config import load_toml, merge, with_overrides
from rlmpc_sumo.errors import ConfigError


def parse_value(text: str):
    """A --set value: TOML (``3``, ``1e-4``, ``true``, ``[1, 2]``, ``"a b"``, ``{k = 1}``); text
    that is not a TOML value is taken as the string itself."""
    try:
        parsed = tomllib.loads(f"value = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return parsed["value"] if list(parsed) == ["value"] else text


def parse_sets(items: typing.Iterable[str]) -> dict:
    """``("a.b=1", "a.c=x")`` -> ``{"a": {"b": 1, "c": "x"}}``; a later item wins."""
    out: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        keys = key.strip().split(".")
        if not sep or not all(k.strip() for k in keys):
            raise ConfigError(
                f"--set {item!r}: expected KEY=VALUE with a dotted key (e.g. --set dqn.lr=1e-4)"
            )
        node: dict = {}
        leaf = node
        for k in keys[:-1]:
            leaf = leaf.setdefault(k.strip(), {})
        leaf[keys[-1].strip()] = parse_value(text.strip())
        out = merge(out, node)
    return out


def check_keys(cls, overrides: dict, where: str, prefix: str = "") -> None:
    """ConfigError naming the first dotted key of `overrides` that dataclass `cls` lacks."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key, value in overrides.items():
        if key not in names:
            close = difflib.get_close_matches(key, names, n=3)
            hint = f"did you mean {' or '.join(close)}?" if close else f"keys: {', '.join(names)}"
            owner = f"{prefix.rstrip('.')} ({cls.__name__})" if prefix else cls.__name__
            raise ConfigError(f"{where} {prefix}{key}: unknown key of {owner}; {hint}")
        if dataclasses.is_dataclass(hints[key]) and isinstance(value, dict):
            check_keys(hints[key], value, where, f"{prefix}{key}.")


def options_given(ctx: click.Context, options: dict, table: dict) -> dict:
    """The options of `table` (option name -> its key path in the config) typed on the command
    line, as a nested override dict."""
    out: dict = {}
    for name, path in table.items():
        if ctx.get_parameter_source(name) != click.core.ParameterSource.COMMANDLINE:
            continue
        node = out
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = options[name]
    return out


def resolve(base, config_file: Path | None = None, given: dict | None = None, sets=()):
    """`base` with the --config file, the command's options (`given`, nested) and the --set
    items over it, in that order; returns (the config, all the layers' overrides merged)."""
    layers = []
    if config_file is not None:
        layers.append((load_toml(config_file), str(config_file)))
    if given:
        layers.append((given, "command line"))
    if sets:
        overrides = parse_sets(sets)
        check_keys(type(base), overrides, "--set")
        layers.append((overrides, "--set"))
    cfg, merged = base, {}
    for overrides, where in layers:
        cfg = with_overrides(cfg, overrides, where)
        merged = merge(merged, overrides)
    return cfg, merged


def config_options(
    config_name: str, tables: str, example: str, preset: bool = False, config_file: bool = True
):
    """--config FILE (as `config_file`; its `tables` named in the help), --preset NAME (as
    `preset`, where the command has presets) and --set KEY=VALUE (repeatable, as `sets`; an
    `example` in the help) for a command resolving a `config_name`."""

    def decorate(f):
        f = click.option(
            "--set",
            "sets",
            multiple=True,
            metavar="KEY=VALUE",
            help=f"Set one {config_name} key, dotted, to a TOML value (else a string), e.g. "
            f"--set {example}; repeatable; wins over every other option.",
        )(f)
        if preset:
            f = click.option(
                "--preset",
                default=None,
                metavar="NAME",
                help="Named preset of the env, learner and network configs (rlmpc_sumo/"
                "presets.py): 'default' (what train runs by default) or 'paper' (the paper's "
                "literal setup). Default: default.",
            )(f)
        if config_file:
            f = click.option(
                "--config",
                "config_file",
                type=click.Path(path_type=Path),
                default=None,
                help=f"TOML file of {config_name} keys (e.g. {tables}); the command's options "
                f"and --set win over it{', it wins over --preset' if preset else ''}.",
            )(f)
        return f

    return decorate
