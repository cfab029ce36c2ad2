"""`rlmpc-sumo scenarios check`: its numbers are those of simulate's episodes of the same seeds
under each fixed action, a scenario nobody could drive exits 1 saying why, bad input exits 2."""

import re

import pandas as pd

from rlmpc_sumo.env.intersection_env import ACTION_NAMES

EPISODES, SEED = 8, 2  # seed 2: "give way" collides early and the ceiling is below 1 (SM ego)
# the default env before feasible starts (10-55 m before the crossing point, the paper's draws):
# degenerate, so that every printed number counts
OLD_ENV = {
    "episode.feasible_start": "false",
    "traffic.feasible_start": "false",
    "episode.ego_spawn_distance_m": "[10.0, 55.0]",
    "traffic.spawn_distance_m": "[10.0, 55.0]",
}


def _sets(prefix: str) -> list[str]:
    return [arg for key, value in OLD_ENV.items() for arg in ("--set", f"{prefix}{key}={value}")]


def test_printed_numbers_equal_a_recount_of_simulate_episodes(tmp_path, rlmpc_main):
    check = rlmpc_main(
        "scenarios", "check", "single", "--controller", "sm", "--episodes", EPISODES,
        "--seed", SEED, "--out", tmp_path / "check", *_sets("env."),
    )  # fmt: skip
    assert check.returncode in (0, 1), check.stderr
    outcomes = {}
    for action in ACTION_NAMES:
        sim = rlmpc_main(
            "simulate", "--scenario", "single", "--ego", "sm", "--action", action,
            "--episodes", EPISODES, "--seed", SEED, "--out", tmp_path / action, *_sets(""),
        )  # fmt: skip
        assert sim.returncode == 0, sim.stderr
        outcomes[action] = pd.read_csv(tmp_path / action / "episodes.csv").sort_values("episode")
    survivable = pd.concat([(f.outcome == "success").reset_index(drop=True) for f in
                            outcomes.values()], axis=1).any(axis=1)  # fmt: skip
    gw = outcomes["give_way"]
    hits = gw[gw.outcome == "collision"]
    early = int((hits.episode_time_s <= 2.0).sum())
    assert 0 < early and survivable.mean() < 1  # the seed makes every number below count

    out = check.stdout
    ceiling = re.search(r"hindsight ceiling: ([\d.]+) \(no fixed action survives (\d+) of", out)
    assert float(ceiling[1]) == round(survivable.mean(), 3)
    assert int(ceiling[2]) == int((~survivable).sum())
    gw_line = re.search(r"'give way' always: (\d+) collisions .*?, (\d+) of them in the first", out)
    assert (int(gw_line[1]), int(gw_line[2])) == (len(hits), early)
    assert f"at {hits.episode_time_s.min():.2f} / " in out
    for action, frame in outcomes.items():
        assert f"{action} {(frame.outcome == 'success').mean():.2f}" in out
    assert "ego spawn: 10-30 m/s, 10-55 m from the crossing point" in out
    assert "single crossing 0: 99.00-105.00 m" in out
    assert re.search(r"background-background collisions: in \d+ of 48 episodes", out)
    # exit 1 exactly when degenerate, and the report on disk says the same
    assert check.returncode == int(survivable.mean() < 0.9 or early / EPISODES > 0.02)
    assert (tmp_path / "check" / "check.md").read_text().splitlines()[2:] == out.splitlines()[:-1]


def test_a_scenario_that_starts_too_close_and_fast_exits_1_naming_why(tmp_path, rlmpc_main):
    # the ego 10-11 m before the crossing at 29-30 m/s: a stop needs ~90 m; with feasible starts
    # (the default) its speed is capped where it can stop, and the same ranges are no problem
    near = (
        "--set", "env.episode.ego_spawn_distance_m=[10.0, 11.0]",
        "--set", "env.episode.ego_spawn_speed_mps=[29.0, 30.0]",
    )  # fmt: skip
    check = ("scenarios", "check", "single", "--controller", "sm", "--episodes", 6, *near)
    result = rlmpc_main(*check, *_sets("env."), *near)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "ego spawn: 29-30 m/s, 10-11 m" in result.stdout
    assert re.search(r"degenerate: .*'give way' collides within 2 s in [\d.]+% of", result.stdout)
    feasible = rlmpc_main(*check)
    assert "0 of them in the first 2 s" in feasible.stdout, feasible.stdout + feasible.stderr


def test_bad_scenario_or_option_exits_2_with_one_message(tmp_path, rlmpc_main):
    unknown = rlmpc_main("scenarios", "check", "no_such_scenario", "--controller", "sm")
    assert unknown.returncode == 2
    assert unknown.stderr.startswith("error: ") and unknown.stderr.count("\n") == 1
    assert "no_such_scenario" in unknown.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'bad'\n[ego\n")
    spec = rlmpc_main("scenarios", "check", bad, "--controller", "sm")
    assert spec.returncode == 2 and spec.stderr.startswith("error: ")
    key = rlmpc_main("scenarios", "check", "single", "--set", "env.episode.nope=1")
    assert key.returncode == 2 and "nope" in key.stderr
