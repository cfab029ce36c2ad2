"""Run folders: every run writes its config, command line, seed and git revision next to its
results, so any number in a CSV can be traced back to the exact code and settings."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

from rlmpc_sumo.errors import ConfigError


def git_revision() -> str:
    """The current commit (with '-dirty' if the tree has changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[1]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
        ).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def check_run_dir(path: Path, resume: bool = False) -> None:
    """Refuse, before anything is made or said, what `prepare_run_dir` cannot use: a file at
    `path`, or (unless `resume`) a folder holding results."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"--out {path} is a file, not a folder; choose another --out")
    if not resume and path.is_dir() and any(path.glob("*.csv")):
        raise ConfigError(
            f"{path} already holds results; choose a new --out"
            + (" or pass --resume" if (path / "checkpoints").exists() else "")
        )


def prepare_run_dir(path: Path, resume: bool = False) -> Path:
    """Create the run folder (must be writable); refuse to mix a new run into an old one."""
    path = Path(path)
    check_run_dir(path, resume)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(
            f"cannot write to output folder {path}: {exc.strerror}; choose another --out"
        ) from None
    return path


def strict_json(data, **kwargs) -> str:
    """`json.dumps(data, **kwargs)` that strict JSON readers accept: a float that is NaN or
    infinite (a rate with no episode behind it, d_cross_m of a single crossing) is null."""
    return json.dumps(_finite_or_none(data), allow_nan=False, **kwargs)


def _finite_or_none(value):
    if isinstance(value, float):  # numpy's float64 too
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite_or_none(v) for key, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def relative_path(path) -> str:
    """`path` relative to the working folder when it is an absolute path under it, else as
    given: records name paths as a user of a clone types them, never the machine's folders."""
    p = Path(path)
    if p.is_absolute() and p.is_relative_to(Path.cwd()):
        return str(p.relative_to(Path.cwd()))
    return str(path)


def _command_arg(arg: str) -> str:
    """A command-line argument with an absolute path under the working folder made relative
    (also the value of `--option=/path`)."""
    option, eq, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    return option + eq + relative_path(value) if value.startswith("/") else arg


def write_run_info(
    path: Path, config, seed: int, extra: dict | None = None, name: str = "run.json"
) -> None:
    """config.json (the resolved config) and `name` (command, seed, git revision)."""
    cfg = dataclasses.asdict(config) if dataclasses.is_dataclass(config) else config
    (Path(path) / "config.json").write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
    info = {
        "command": " ".join([Path(sys.argv[0]).name] + [_command_arg(a) for a in sys.argv[1:]]),
        "seed": seed,
        "git_revision": git_revision(),
        **(extra or {}),
    }
    (Path(path) / name).write_text(json.dumps(info, indent=2) + "\n")
