"""Run records are self-contained: run.json names no folder of the machine that wrote it, and no
committed record under results/ or docs/ carries an absolute path of a build machine."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from rlmpc_sumo.rundir import relative_path, write_run_info

REPO = Path(__file__).resolve().parents[2]
# an absolute path into a build machine's work, tmp, root, home or opt folder
MACHINE_PATH = re.compile(r"(?<![\w.~-])/(?:work|tmp|root|home|opt)/")


def test_run_json_has_no_cwd_and_no_absolute_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "results" / "run"
    out.mkdir(parents=True)
    ckpt = tmp_path / "results" / "train" / "checkpoints" / "final.pt"
    argv = ["rlmpc-sumo", "evaluate", "--checkpoint", str(ckpt), f"--out={out}", "--seed", "7"]
    monkeypatch.setattr(sys, "argv", argv)
    write_run_info(out, {"episodes": 3}, 7)
    text = (out / "run.json").read_text()
    info = json.loads(text)
    assert "cwd" not in info
    assert str(tmp_path) not in text
    assert info["command"] == (
        "rlmpc-sumo evaluate --checkpoint results/train/checkpoints/final.pt "
        "--out=results/run --seed 7"
    )
    assert list(info)[:3] == ["command", "seed", "git_revision"]


def test_relative_path_keeps_paths_outside_the_working_folder_as_given(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert relative_path(tmp_path / "a" / "b.pt") == str(Path("a") / "b.pt")
    assert relative_path("a/b.pt") == "a/b.pt"
    assert relative_path("../x/b.pt") == "../x/b.pt"
    outside = tmp_path.parent / "elsewhere" / "b.pt"
    assert relative_path(outside) == str(outside)


def _tracked(*folders: str) -> list[Path]:
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *folders],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [REPO / name for name in listed.split("\0") if name]


def test_no_committed_record_names_a_build_machine_folder():
    found = []
    for path in _tracked("results", "docs"):
        data = path.read_bytes()
        if b"\0" in data[:8192]:  # checkpoints, images: not text
            continue
        for number, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:120]}")
    assert not found, "absolute paths of a build machine:\n" + "\n".join(found[:50])
