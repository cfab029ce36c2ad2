"""The digest of `analyze learned` (analysis/learned_digest.py) on hand-built frames: the action
mix, where each policy leaves take way, the paired outcome counts and difference, the paired
median time to cross, learned.md; and the errors of a wrong --results folder."""

import json

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from rlmpc_sumo.analysis import learned_digest as digest
from rlmpc_sumo.analysis.learned import gzip_csv, plan, write_bytes
from rlmpc_sumo.cli import cli as main
from rlmpc_sumo.errors import ConfigError

pytestmark = pytest.mark.unit

S, C, T = "success", "collision", "timeout"


def _decisions() -> pd.DataFrame:
    rows = [  # policy, action, allowed, ttc gap [s], distance to the zone [m], nearest car
        ("agent", "take_way", "TG1", 3.0, 30.0, 1),
        ("agent", "give_way", "TG12", -3.0, 20.0, 2),
        ("agent", "follow_1", "TG12", -3.0, 5.0, 2),  # not the nearest car
        ("agent", "take_way", "T", -3.0, 5.0, 1),  # no choice: not in (b)
        ("agent", "give_way", "G1", np.nan, 40.0, np.nan),  # take way masked: not in (b)
        ("agent", "take_way", "TG", np.nan, np.nan, np.nan),  # past the last zone: dropped
        ("random", "follow_1", "TG1", 3.0, 30.0, 1),  # the nearest car
        ("random", "take_way", "TG1", -3.0, 20.0, 1),
        ("random", "give_way", "TG", np.nan, -1.0, np.nan),
    ]
    columns = ["policy", "action", "allowed", "ttc_gap_s", "ego_to_zone_m", "car_slot"]
    frame = pd.DataFrame(rows, columns=columns)
    return frame.assign(scenario="single")


def _outcomes() -> pd.DataFrame:
    """4 episodes, the agent with seeds 1 and 2, the random rule once."""
    agent = {1: [S, S, C, S], 2: [S, T, S, S]}
    times = {1: [3.0, 4.0, 9.0, 5.0], 2: [4.0, 9.0, 6.0, 5.0], None: [9.0, 6.0, 7.0, 9.0]}
    rows = [("agent", seed, k, o, times[seed][k]) for seed, os in agent.items()
            for k, o in enumerate(os)]  # fmt: skip
    rows += [("random", None, k, o, times[None][k]) for k, o in enumerate([C, S, S, C])]
    frame = pd.DataFrame(rows, columns=["policy", "seed", "episode", "outcome", "time_to_cross_s"])
    return frame.assign(scenario="single")


def test_the_action_mix_counts_the_decisions_before_the_last_zone():
    mix = digest.action_mix(digest.before_crossing(_decisions())).set_index("policy")
    assert mix.loc["agent", "decisions"] == 5 and mix.loc["random", "decisions"] == 3
    assert mix.loc["agent", "take_way"] == pytest.approx(2 / 5)
    assert mix.loc["agent", "give_way"] == pytest.approx(2 / 5)
    assert mix.loc["agent", "follow_1"] == pytest.approx(1 / 5)
    assert mix.loc["random", "follow_2"] == 0.0
    assert mix.loc["random", ["take_way", "give_way", "follow_1"]].tolist() == [1 / 3] * 3


def test_departures_from_take_way_by_gap_only_where_there_was_a_choice():
    d = digest.before_crossing(_decisions())
    table = digest.departures(d, "ttc_gap_s", digest.GAP_BINS_S, "s")
    by = table.set_index(["bin", "policy"])
    assert by.loc[("[-4, -2) s", "agent"), "decisions"] == 2  # "T" alone and "G1" left out
    assert by.loc[("[-4, -2) s", "agent"), "not_take_way"] == 1.0
    assert by.loc[("[-4, -2) s", "agent"), "give_way"] == 0.5
    assert by.loc[("[-4, -2) s", "agent"), "follow"] == 0.5
    assert by.loc[("[-4, -2) s", "agent"), "follow_nearest"] == 0.0
    assert by.loc[("[2, 4) s", "random"), "follow_nearest"] == 1.0
    assert by.loc[("[2, 4) s", "agent"), "not_take_way"] == 0.0
    assert by.loc[("[2, 4) s", "random"), "not_take_way"] == 1.0
    assert by.loc[("[-4, -2) s", "random"), "not_take_way"] == 0.0
    assert by.loc[(digest.NO_CAR, "random"), "give_way"] == 1.0
    assert len(table) == 5
    zone = digest.departures(d, "ego_to_zone_m", digest.ZONE_BINS_M, "m").set_index("bin")
    assert zone.loc["< 0 m", "policy"] == "random" and zone.loc["[0, 10) m", "follow"] == 1.0


def test_paired_outcomes_count_the_pairs_and_the_difference():
    p = digest.paired_outcomes(_outcomes()).iloc[0]
    assert (p["seeds"], p["episodes"], p["pairs"]) == (2, 4, 8)
    assert (p["agent_only"], p["random_only"], p["both"], p["neither"]) == (4, 2, 2, 0)
    assert p["agent_success"] == 0.75 and p["random_success"] == 0.5
    assert p["success_diff"] == pytest.approx(0.25)
    assert p["collision_diff"] == pytest.approx(1 / 8 - 1 / 2)
    assert p["success_diff_lo"] <= 0.25 <= p["success_diff_hi"]
    assert -1 <= p["success_diff_lo"] < p["success_diff_hi"] <= 1
    cross = digest.outcome_crosstab(_outcomes(), "single")
    assert cross.loc[S, C] == 4 and cross.loc[S, S] == 2 and cross.loc[C, S] == 1
    assert cross.loc[T, S] == 1 and cross.to_numpy().sum() == 8


def test_paired_time_is_over_the_pairs_both_succeeded_in():
    t = digest.paired_time(_outcomes()).iloc[0]
    # both succeeded: episode 1 seed 1 (4 vs 6 s) and episode 2 seed 2 (6 vs 7 s)
    assert t["pairs_both_success"] == 2
    assert t["agent_median_s"] == 5.0 and t["random_median_s"] == 6.5
    assert (t["agent_earlier"], t["agent_later"], t["same_time"]) == (2, 0, 0)
    assert t["median_diff_s"] == -1.5 and t["mean_diff_s"] == -1.5
    assert -2.0 <= t["median_diff_lo_s"] <= -1.5 <= t["median_diff_hi_s"] <= -1.0
    assert -2.0 <= t["mean_diff_lo_s"] < t["mean_diff_hi_s"] <= -1.0


def test_paired_statistic_takes_the_finite_pairs_and_their_seeds():
    a = np.array([[1.0, 3.0], [np.nan, 2.0], [5.0, 5.0]])
    b = np.array([[0.0], [1.0], [np.nan]])
    rng = np.random.default_rng(0)
    assert digest.paired_statistic(a, b, 50, rng, np.mean)[0] == pytest.approx(5 / 3)  # 1, 3, 1
    assert digest.paired_statistic(a, b, 50, rng)[0] == 1.0


def test_the_discordant_episodes_name_their_seeds():
    assert digest.discordant(_outcomes(), "single", True) == "0 (s1, s2), 3 (s1, s2)"
    assert digest.discordant(_outcomes(), "single", False) == "1 (s2), 2 (s1)"
    same = _outcomes().assign(outcome="success")
    assert digest.discordant(same, "single", True) == "none"


def test_other_episodes_are_an_error():
    o = _outcomes()
    with pytest.raises(ConfigError, match="other episodes"):
        digest.paired_outcomes(o[~((o["policy"] == "random") & (o["episode"] == 3))])
    with pytest.raises(ConfigError, match="other episodes"):
        digest.paired_outcomes(o[~((o["seed"] == 2) & (o["episode"] == 3))])


def test_learned_md_quotes_the_numbers():
    text = digest.markdown(_decisions(), _outcomes(), 4, 7)
    assert "same 4 test episodes per seed (seed set 7)" in text
    assert "(8 of 9; after it" in text
    assert "the agent alone succeeded in 4, the random rule alone in 2, both in 2" in text
    assert "agent minus random +25.0 [" in text
    assert "earlier in 2, later in 0, at the same step in 0" in text
    assert "Agent minus random: median -1.50 s [" in text
    assert "agent alone succeeded in: 0 (s1, s2), 3 (s1, s2); the random rule alone: 1 (s2)" in text
    assert "| agent | 5 | 40.0 | 40.0 | 20.0 | 0.0 | 0.0 | 0.0 |" in text


def test_decisions_gzip_is_the_same_bytes_for_the_same_rows(tmp_path):
    frame = _decisions()
    data = gzip_csv(frame)
    assert data == gzip_csv(frame.copy())
    path = tmp_path / "decisions.csv.gz"
    assert write_bytes(path, data, False) and not write_bytes(path, data, False)
    with pytest.raises(ConfigError, match="--force"):
        write_bytes(path, gzip_csv(frame.head(2)), False)
    pd.testing.assert_frame_equal(pd.read_csv(path), frame, check_dtype=False)


def test_a_wrong_results_folder_is_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["analyze", "learned", "--results", "missing", "--out", "out"]
    res = CliRunner().invoke(main, args)  # the error main() prints as one line, exit code 2
    assert isinstance(res.exception, ConfigError)
    assert str(res.exception).startswith("missing does not exist or is not a folder")
    (tmp_path / "v3").mkdir()
    (tmp_path / "v3" / "config.json").write_text(json.dumps({"scenarios": ["single"]}))
    with pytest.raises(ConfigError, match=r"no runs/mpc_<scenario>_s<seed>/checkpoints/final.pt"):
        plan(tmp_path / "v3", tmp_path / "out")
    assert not (tmp_path / "out").exists()
