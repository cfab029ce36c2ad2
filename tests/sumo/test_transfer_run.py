"""`rlmpc-sumo analyze transfer` for real: protocol v3's committed checkpoint on protocol v4's
test episodes keeps its own prediction and takes v4's world, its episodes are v4's (the pairing
`analyze compare --against` checks), a second call runs nothing, --seed-set validation runs
v4's validation episodes, and bad input is refused."""

import json
import shutil
from pathlib import Path

import pandas as pd

from rlmpc_sumo.experiment.statistics import SAME_EPISODE_COLUMNS, episode_outcomes

ROOT = Path(__file__).resolve().parents[2]
V4 = ROOT / "results/protocol_v4"


def _v4_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "v4"
    folder.mkdir()
    shutil.copy(V4 / "config.json", folder / "config.json")
    return folder


def test_transfer_takes_the_world_keeps_the_agent_and_pairs(tmp_path, v3_single_run, rlmpc_main):
    _v4_folder(tmp_path)
    args = ["analyze", "transfer", "--results", "v3", "--env-of", "v4", "--out", "out",
            "--episodes", "2"]  # fmt: skip
    res = rlmpc_main(*args, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    run = tmp_path / "out/evals/mpc_single_s1_final"
    env = json.loads((run / "config.json").read_text())["env"]
    v4_env = json.loads((V4 / "config.json").read_text())["train"]["env"]
    for world in ("episode", "traffic", "sumo"):  # (fields added since: their defaults)
        assert {k: env[world][k] for k in v4_env[world]} == v4_env[world], world
    assert env["episode"]["ego_spawn_distance_m"] == [45.0, 90.0]
    assert env["prediction"]["model"] == "constant_velocity"  # v3's own, not v4's intention
    assert (env["infeasible_mask"], env["infeasible_fallback"]) == (True, "least_violation")
    # the same test episodes as v4's agents (what compare --against pairs on)
    v4_episodes = pd.read_csv(V4 / "evals/sm_single_s1_final/episodes.csv").head(2)
    mine = pd.read_csv(run / "episodes.csv")
    cols = list(SAME_EPISODE_COLUMNS)
    pd.testing.assert_frame_equal(mine[cols], v4_episodes[cols])
    assert episode_outcomes(tmp_path / "out", "mpc", "single", "final").shape == (2, 1)
    recorded = json.loads((tmp_path / "out/config.json").read_text())
    assert recorded["test_seed"] == 7 and recorded["eval_episodes"] == 2
    assert recorded["train"]["env"]["episode"]["feasible_start"] is True
    assert recorded["train"]["safety"]["infeasible_fallback"] == "least_violation"
    assert "| MPC | single | 1 |" in (tmp_path / "out/transfer.md").read_text()
    stamp = (run / "episodes.csv").stat().st_mtime_ns
    again = rlmpc_main(*args, cwd=tmp_path)  # finished: only the table again
    assert again.returncode == 0, again.stderr
    assert (run / "episodes.csv").stat().st_mtime_ns == stamp
    args[args.index("out")] = "val"
    val = rlmpc_main(*args, "--seed-set", "validation", cwd=tmp_path)
    assert val.returncode == 0, val.stderr
    episodes = pd.read_csv(tmp_path / "val/evals/mpc_single_s1_final/episodes.csv")
    assert episodes["seed"].tolist() == [2019, 2019]  # v4's eval_seed, never its test set
    assert json.loads((tmp_path / "val/config.json").read_text())["test_seed"] == 2019
    assert "analyze compare" in (tmp_path / "out/transfer.md").read_text()
    assert "analyze compare" not in (tmp_path / "val/transfer.md").read_text()  # test sets only


def test_transfer_refuses_bad_folders(tmp_path, v3_single_run, rlmpc_main):
    v4 = _v4_folder(tmp_path)
    same = rlmpc_main("analyze", "transfer", "--results", "v3", "--env-of", "v3", "--out", "o",
                      cwd=tmp_path)  # fmt: skip
    assert same.returncode != 0 and "same folder" in same.stderr
    missing = rlmpc_main("analyze", "transfer", "--results", "v3", "--out", "o", cwd=tmp_path)
    assert missing.returncode != 0 and "--env-of" in missing.stderr
    config = json.loads((v4 / "config.json").read_text())
    config["scenarios"] = ["double"]
    (v4 / "config.json").write_text(json.dumps(config))
    v3 = json.loads((v3_single_run / "config.json").read_text())
    v3["scenarios"] = ["single"]
    (v3_single_run / "config.json").write_text(json.dumps(v3))
    disjoint = rlmpc_main("analyze", "transfer", "--results", "v3", "--env-of", "v4",
                          "--out", "o", cwd=tmp_path)  # fmt: skip
    assert disjoint.returncode != 0 and "no scenario in both" in disjoint.stderr
    assert "Traceback" not in same.stderr + missing.stderr + disjoint.stderr
