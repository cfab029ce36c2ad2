"""The variants of a sweep file: a `[common]` reproduce config, `[variants.NAME]` tables merged
over it, and/or a `[grid]` of dotted keys to lists (one variant per combination); each variant
is a complete ReproduceConfig with its own reproduction folder (results/configs/ablation_*.toml).
"""

import itertools
from pathlib import Path

from rlmpc_sumo.config import load_toml, with_overrides
from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.experiment.protocol import ReproduceConfig


def nested(dotted: str, value) -> dict:
    """{"a.b.c": v} -> {"a": {"b": {"c": v}}}."""
    node: dict = {}
    keys = dotted.split(".")
    cur = node
    for key in keys[:-1]:
        cur = cur.setdefault(key, {})
    cur[keys[-1]] = value
    return node


def merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for key, value in b.items():
        out[key] = (
            merge(out[key], value)
            if isinstance(value, dict) and isinstance(out.get(key), dict)
            else value
        )
    return out


def grid_variants(grid: dict, path: Path) -> dict[str, dict]:
    """[grid] "a.b.c" = [v1, v2], ... -> one variant per combination, named "c=v1,..."."""
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{path} [grid] {key!r}: expected a non-empty list of values")
    variants: dict[str, dict] = {}
    if not grid:
        return variants
    for combo in itertools.product(*grid.values()):
        name = ",".join(f"{k.split('.')[-1]}={v}" for k, v in zip(grid, combo, strict=True))
        overrides: dict = {}
        for key, value in zip(grid, combo, strict=True):
            overrides = merge(overrides, nested(key, value))
        variants[name] = overrides
    return variants


def variant_configs(path: Path, base: ReproduceConfig | None = None) -> dict[str, ReproduceConfig]:
    """The variants of a sweep / ablation spec, each a complete ReproduceConfig: `base`
    (default `ReproduceConfig()`) with `[common]` plus each `[variants.NAME]` table over it, and
    one variant per combination of `[grid]`."""
    spec = load_toml(path)
    unknown = sorted(set(spec) - {"common", "variants", "grid"})
    if unknown or not (spec.get("variants") or spec.get("grid")):
        raise ConfigError(
            f"{path}: needs [common] and [variants.NAME] or [grid] tables (unknown: {unknown})"
        )
    base = base if base is not None else ReproduceConfig()
    common = with_overrides(base, spec.get("common", {}), f"{path} [common]")
    variants = dict(spec.get("variants", {}))
    for name, overrides in grid_variants(spec.get("grid", {}), path).items():
        if name in variants:
            raise ConfigError(f"{path}: grid point {name!r} is also a [variants] table")
        variants[name] = overrides
    return {
        name: with_overrides(common, overrides, f"{path} [variants.{name}]")
        for name, overrides in variants.items()
    }


def select_variants(configs: dict, names: str, path: Path) -> dict:
    """The comma-separated subset `names` of a sweep file's variants, in that order (all if
    empty); an unknown name is a ConfigError."""
    chosen = [v.strip() for v in names.split(",") if v.strip()] or list(configs)
    missing = sorted(set(chosen) - set(configs))
    if missing:
        raise ConfigError(f"unknown variant(s) {missing}; {path} has {list(configs)}")
    return {n: configs[n] for n in chosen}
