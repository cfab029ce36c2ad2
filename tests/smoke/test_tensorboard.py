"""TensorBoard scalars (`--tensorboard`), read back with TensorBoard's own event reader and
checked against the CSVs the same runs write."""

import json

import pandas as pd
import pytest
from conftest import require_extra

from rlmpc_sumo.agent.dqn import lr_at
from rlmpc_sumo.train.trainer import Trainer, train

require_extra("tensorboard")  # the whole module: skips without the extra, fails under CI=true
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402
from test_training import small_cfg  # noqa: E402


def scalars(folder) -> dict[str, dict[int, float]]:
    """tag -> {step: value} of the event files in `folder` (one run of TensorBoard)."""
    events = EventAccumulator(str(folder))
    events.Reload()
    out = {}
    for tag in events.Tags()["scalars"]:
        points = events.Scalars(tag)
        steps = [p.step for p in points]
        assert len(steps) == len(set(steps)), f"{tag}: a step logged twice"
        out[tag] = {p.step: p.value for p in points}
    return out


def test_training_scalars_match_the_csvs_across_an_interrupted_run(tmp_path, monkeypatch):
    cfg = small_cfg(tensorboard=True)
    real_learn = Trainer._learn

    def crash_at_9(self, result):
        if result.index == 9:
            raise KeyboardInterrupt  # logged episodes 7..9 lie after the checkpoint at 6
        real_learn(self, result)

    monkeypatch.setattr(Trainer, "_learn", crash_at_9)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "run", show_progress=False)
    monkeypatch.setattr(Trainer, "_learn", real_learn)
    train(cfg, tmp_path / "run", resume=True, show_progress=False)
    assert len(list((tmp_path / "run").glob("events.out.tfevents.*"))) == 2

    got = scalars(tmp_path / "run")  # the resumed process purged steps 7..9 of the first
    rows = pd.read_csv(tmp_path / "run" / "train_episodes.csv")
    steps = list(rows["episode"] + 1)  # x-axis: training episodes done
    assert list(got["episode/return"]) == steps == list(range(1, 13))
    assert list(got["episode/return"].values()) == pytest.approx(rows["reward"], abs=1e-6)
    assert list(got["episode/length"].values()) == rows["n_decisions"].tolist()
    for outcome in ("success", "collision", "timeout"):
        wanted = (rows["outcome"] == outcome).astype(float).tolist()
        assert list(got[f"episode/{outcome}"].values()) == wanted
    assert list(got["train/epsilon"].values()) == pytest.approx(rows["epsilon"], rel=1e-6)
    assert list(got["train/updates"].values()) == rows["updates"].tolist()
    learned = rows.dropna(subset=["loss"])
    assert len(learned) > 0 and list(got["train/loss"]) == list(learned["episode"] + 1)
    # the CSV keeps 6 decimals (records.FLOAT_FORMAT): a small loss is rounded there
    assert list(got["train/loss"].values()) == pytest.approx(learned["loss"], rel=1e-5, abs=1e-6)
    # per round (2 episodes with one worker): the learning rate it used, its update rate
    assert list(got["train/lr"]) == list(range(2, 13, 2))
    for end, lr in got["train/lr"].items():
        assert lr == pytest.approx(lr_at(end - 2, cfg.dqn), rel=1e-6)
    assert all(v > 0 for v in got["train/updates_per_s"].values())
    # per evaluation: the rates and the learning diagnostics of evals.csv
    evals = pd.read_csv(tmp_path / "run" / "evals.csv").set_index("after_episodes")
    for column in ("success_rate", "collision_rate", "timeout_rate", "q_last_success"):
        column_values = evals[column].dropna()
        assert got.get(f"eval/{column}", {}).keys() == set(column_values.index)
        assert list(got[f"eval/{column}"].values()) == pytest.approx(column_values, rel=1e-5)
    for column in ("action_gap_median", "switches_mean", "fixed_ceiling", "lost_to_fixed"):
        assert list(got[f"eval/{column}"]) == [6, 12]
        assert list(got[f"eval/{column}"].values()) == pytest.approx(evals[column], rel=1e-5)


SWEEP = """
[common]
seeds = [1]
episodes = 4
eval_episodes = 2
workers = 1
controllers = ["sm"]
scenarios = ["single"]
baseline_actions = ["take_way"]
bootstrap_samples = 50
[common.train]
eval_every = 4
checkpoint_every = 4
eval_fixed_actions = ["take_way"]
[common.train.dqn]
learning_starts = 20
epsilon_decay_episodes = 4
[variants.lr_high.train.dqn]
lr = 1e-3
"""


def test_a_sweep_logs_one_tensorboard_run_per_training_run_and_evaluation(tmp_path, rlmpc_main):
    from tensorboard.backend.event_processing.plugin_event_multiplexer import EventMultiplexer

    (tmp_path / "sweep.toml").write_text(SWEEP)
    r = rlmpc_main("sweep", "--config", "sweep.toml", "--tensorboard", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    runs = EventMultiplexer().AddRunsFromDirectory(str(tmp_path / "o"))  # tensorboard --logdir
    runs.Reload()
    kinds = ("runs/sm_single_s1", "evals/sm_single_s1_final", "evals/sm_single_s1_best")
    # the baselines log nothing (no learner, no agent's evaluation)
    assert set(runs.Runs()) == {f"lr_high/{kind}" for kind in kinds}
    run = tmp_path / "o" / "lr_high" / "runs" / "sm_single_s1"
    evals = pd.read_csv(run / "evals.csv")
    assert scalars(run)["eval/success_rate"] == {4: pytest.approx(evals["success_rate"].iloc[-1])}
    lrs = list(scalars(run)["train/lr"].values())
    assert lrs == pytest.approx([1e-3], rel=1e-6)  # the variant's (one round of 4 episodes)
    # an evaluation (`evaluate`): each episode at its index, the rates at the trained episodes
    final = tmp_path / "o" / "lr_high" / "evals" / "sm_single_s1_final"
    got, rows = scalars(final), pd.read_csv(final / "episodes.csv")
    assert list(got["episode/return"]) == rows["episode"].tolist() == [0, 1]
    assert list(got["episode/return"].values()) == pytest.approx(rows["reward"], abs=1e-6)
    assert list(got["episode/length"].values()) == rows["n_decisions"].tolist()
    assert list(got["episode/success"].values()) == (rows["outcome"] == "success").tolist()
    summary = json.loads((final / "summary.json").read_text())
    for key in ("success_rate", "collision_rate", "timeout_rate"):
        assert got[f"eval/{key}"] == {4: pytest.approx(summary[key])}
    assert got["eval/switches_mean"] == {4: pytest.approx(summary["switches_mean"])}
    assert got["eval/mean_reward"] == {4: pytest.approx(rows["reward"].mean(), abs=1e-6)}
    assert (
        got["eval/action_gap_median"][4] >= 0
        and "eval/q_last_success" in got
        or ("eval/q_last_collision" in got or "eval/q_last_timeout" in got)
    )
    assert "eval/lost_to_fixed" not in got  # the hindsight diagnostics are a training run's


COMMITTED = "results/ablations/base/runs/sm_single_s1/checkpoints/final.pt"


@pytest.mark.parametrize(
    "args",
    [
        ["train", "--episodes", "2"],
        ["evaluate", "--checkpoint", COMMITTED, "--episodes", "2"],
        ["reproduce", "--episodes", "2"],
        ["sweep", "--config", "sweep.toml"],
    ],
)
def test_tensorboard_missing_is_one_line_naming_the_extra(tmp_path, monkeypatch, rlmpc_main, args):
    import sys
    from pathlib import Path

    (tmp_path / "sweep.toml").write_text(SWEEP)
    if args[0] == "evaluate":
        args[2] = str(Path(__file__).resolve().parents[2] / COMMITTED)
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as if not installed
    r = rlmpc_main(*args, "--tensorboard", "--out", "o", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == (
        'error: --tensorboard needs the tensorboard package: pip install -e ".[tensorboard]"'
    )
