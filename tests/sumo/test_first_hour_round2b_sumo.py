"""A new user's first hour, round two (issue 50, item 12), the parts that simulate: `simulate`
ends with a readable line of its outcomes, and `replay` shows its progress while it runs."""

import json

import pandas as pd


def test_simulate_ends_with_a_readable_line_of_its_outcomes(tmp_path, rlmpc_main):
    r = rlmpc_main("simulate", "--episodes", "2", "--out", "s", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    outcomes = pd.read_csv(tmp_path / "s" / "episodes.csv")["outcome"].value_counts()
    n = {k: int(outcomes.get(k, 0)) for k in ("success", "collision", "timeout")}
    assert r.stdout.strip().splitlines()[-1] == (
        f"wrote s/episodes.csv and trips.csv: 2 episodes, {n['success']} succeeded, "
        f"{n['collision']} collided, {n['timeout']} timed out"
    )


def test_replay_shows_its_progress(tmp_path, rlmpc_main):
    args = ["--ego", "sm", "--action", "take_way", "--seed", "7", "--episode", "8"]
    r = rlmpc_main("replay", *args, "--out", "r", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    decisions = json.loads((tmp_path / "r" / "summary.json").read_text())["n_decisions"]
    err = r.stderr.replace("\r", "\n")
    assert f"replaying: {decisions} decisions" in err, err  # one per decision, as they run
    for stage in ("drawing space_time.png", "writing episode.gif"):
        assert stage in err, err
