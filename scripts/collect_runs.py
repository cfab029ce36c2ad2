"""Copy the finished part of a `reproduce` folder (e.g. one a worktree is still filling) into the
committed one: finished runs without their large `latest.pt`, their evaluations, and complete
baselines. Unfinished runs and partial batches stay where they are.

    python scripts/collect_runs.py --src ../pv3/results/protocol_v3 --dst results/protocol_v3

Then re-make the tables in the destination (`rlmpc-sumo reproduce ... --summary-only`). A run
counts as finished when it has `checkpoints/final.pt` (written after its last evaluation); a
baseline when its episodes.csv has the folder's `eval_episodes` rows. Copying again is
harmless: files are overwritten with the same content.
"""

import argparse
import json
import shutil
from pathlib import Path

import pandas as pd

from rlmpc_sumo.errors import ConfigError, RlmpcError

LEFT_BEHIND = shutil.ignore_patterns("latest.pt", "*.tmp")  # resume state, not results


def _eval_episodes(folder: Path) -> int:
    path = folder / "config.json"
    if not path.is_file():
        raise ConfigError(f"{folder} has no config.json: not a `rlmpc-sumo reproduce` folder")
    return int(json.loads(path.read_text())["eval_episodes"])


def finished_runs(src: Path) -> list[Path]:
    return sorted(p for p in (src / "runs").glob("*") if (p / "checkpoints" / "final.pt").is_file())


def complete_baselines(src: Path) -> list[Path]:
    n = _eval_episodes(src)
    done = []
    for folder in sorted((src / "baselines").glob("*")):
        episodes = folder / "episodes.csv"
        if episodes.is_file() and len(pd.read_csv(episodes)) == n:
            done.append(folder)
    return done


def collect(src: Path, dst: Path) -> list[str]:
    """Copy what is finished from `src` into `dst`; return the copied folders (relative)."""
    _eval_episodes(src)
    if (dst / "config.json").is_file() and (dst / "config.json").read_text() != (
        src / "config.json"
    ).read_text():
        raise ConfigError(f"{src} and {dst} hold reproductions with different config.json")
    folders = []
    for run in finished_runs(src):
        evals = sorted((src / "evals").glob(f"{run.name}_*"))
        folders += [run] + [e for e in evals if (e / "summary.json").is_file()]
    copied = []
    for folder in folders + complete_baselines(src):
        rel = folder.relative_to(src)
        shutil.copytree(folder, dst / rel, ignore=LEFT_BEHIND, dirs_exist_ok=True)
        copied.append(str(rel))
    if not (dst / "config.json").is_file():
        for name in ("config.json", "run.json"):
            shutil.copy2(src / name, dst / name)
    return copied


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--src", type=Path, required=True, help="the folder a run is filling")
    ap.add_argument("--dst", type=Path, required=True, help="the committed folder")
    args = ap.parse_args()
    try:
        copied = collect(args.src, args.dst)
    except RlmpcError as err:
        raise SystemExit(f"error: {err}") from None
    print("\n".join(copied) if copied else "nothing finished yet")


if __name__ == "__main__":
    main()
