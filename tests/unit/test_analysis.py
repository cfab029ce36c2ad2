"""The analyses (rlmpc_sumo/analysis/, `rlmpc-sumo analyze ...`): their parsing, counting and
pairing pinned on hand-made inputs, their tables re-made from the committed CSVs, and the
command line's rules (where they write, one message for a wrong folder)."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rlmpc_sumo.analysis import baselines, compare, learning_speed, mask, table1
from rlmpc_sumo.analysis import memory as memory_report
from rlmpc_sumo.errors import RlmpcError
from rlmpc_sumo.train.metrics import CTR_MEANING

ROOT = Path(__file__).resolve().parents[2]


def analyze(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    """`rlmpc-sumo analyze ARGS` in this process: (exit code, stdout, stderr)."""
    from rlmpc_sumo.cli import main

    monkeypatch.setattr(sys, "argv", ["rlmpc-sumo", "analyze", *map(str, args)])
    with pytest.raises(SystemExit) as end:
        main()
    out, err = capsys.readouterr()
    return end.value.code, out, err


def test_policy_report_leaves_switches_out_for_evaluations_without_the_column():
    frame = pd.DataFrame({"actions": ["take_way:8;follow_1:20"], "outcome": ["success"]})
    row = baselines.describe(frame)
    assert "switches_mean" not in row and row["share_take_way"] == pytest.approx(8 / 28)


def test_policy_report_pairs_each_fixed_action_on_an_own_network_scenario_name(tmp_path):
    # a scenario name with "_" (own networks): the fixed action's name must still be whole
    def write(folder, outcomes):
        folder.mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(20), "seed": range(20), "outcome": outcomes})
        frame.assign(actions="take_way:3").to_csv(folder / "episodes.csv", index=False)

    write(tmp_path / "evals" / "mpc_tjunction_left_s1_final", ["success"] * 20)
    write(
        tmp_path / "baselines" / "mpc_tjunction_left_give_way", ["success"] * 10 + ["timeout"] * 10
    )
    write(tmp_path / "baselines" / "mpc_tjunction_left_take_way", ["success"] * 19 + ["collision"])
    text = baselines.report(tmp_path)
    assert "wins_vs_give_way" in text and "left_give_way" not in text
    rows = {line.split()[0]: line for line in text.splitlines()}
    diff, lo, hi = (float(x) for x in re.findall(r"[+-]\d\.\d+", rows["success_vs_give_way"]))
    assert diff == pytest.approx(0.5) and 0.25 < lo < 0.5 < hi <= 0.75  # clear of 0
    diff, lo, _ = (float(x) for x in re.findall(r"[+-]\d\.\d+", rows["success_vs_take_way"]))
    assert diff == pytest.approx(0.05) and lo == 0.0  # one episode: not clear of 0


def test_memory_report_reads_growth_after_the_replay_is_full(tmp_path, monkeypatch, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text('{"dqn": {"replay_capacity_episodes": 100}}')
    memory = pd.DataFrame(
        {
            "episode": [100, 200, 300, 400],
            "learner_rss_mb": [300.0, 400.0, 402.0, 404.0],  # fills, then +1 % in 200 episodes
            "worker_rss_mb_max": [450.0, 450.0, 450.0, 450.0],
            "replay_episodes": [100, 200, 200, 200],
        }
    )
    memory.to_csv(run / "memory.csv", index=False)
    row = memory_report.report(run)
    assert row["episodes"] == "200-400"
    assert row["learner_growth_%"] == pytest.approx(1.0)
    assert row["learner_mb_per_1000"] == pytest.approx(20.0)
    assert row["worker_growth_%"] == 0.0
    code, out, _ = analyze(monkeypatch, capsys, "memory", "--results", run)
    assert code == 0 and "200-400" in out
    code, out, err = analyze(monkeypatch, capsys, "memory", "--results", run, "--results", tmp_path)
    assert code == 2 and err == f"error: no memory.csv in {tmp_path}: give training run folders\n"


def test_compare_agents_pairs_the_same_test_episodes(tmp_path):
    study = compare
    outcomes = {  # 4 test episodes; episode 3 is failed by every seed of both agents
        "mpc_single_s1": ["success", "success", "collision", "collision"],
        "mpc_single_s2": ["success", "success", "success", "timeout"],
        "sm_single_s1": ["success", "collision", "success", "collision"],
        "sm_single_s2": ["success", "collision", "collision", "collision"],
    }
    for run, rows in outcomes.items():
        folder = tmp_path / "evals" / f"{run}_final"
        folder.mkdir(parents=True)
        frame = pd.DataFrame({"episode": range(4), "n_cars": 1, "intentions": "take_way"})
        frame.assign(outcome=rows).to_csv(folder / "episodes.csv", index=False)
    row = study.compare(tmp_path, "single", "final", n=200)
    assert row["success mpc - sm"].startswith("+0.250 [")  # 5/8 - 3/8
    assert row["collision mpc - sm"].startswith("-0.375 [")  # 2/8 - 5/8
    assert (row["failed by every seed: both"], row["only mpc"], row["only sm"]) == (1, 0, 1)
    assert study.compare(tmp_path, "double", "final") is None  # no evaluation: no row
    lo, hi = study.paired_difference(
        np.ones((5, 2)), np.zeros((5, 3)), 50, np.random.default_rng(0)
    )[1:]
    assert lo == hi == 1.0

    other = tmp_path / "other" / "evals" / "sm_single_s1_final"  # one seed, every episode won
    other.mkdir(parents=True)
    frame.assign(outcome="success").to_csv(other / "episodes.csv", index=False)
    row = study.compare_against(tmp_path, tmp_path / "other", "sm", "single", "final", n=200)
    assert row["success difference"].startswith("-0.625 [")  # 3/8 - 4/4
    assert (row["success other"], row[f"seeds ({tmp_path.name}, other)"]) == ("1.000", "2, 1")
    assert row["time to cross"] == "-"  # no time column: nothing to compare
    for folder, times in ((other, [2.0, 2.0, 2.0, 2.0]), (tmp_path / "evals/sm_single_s1_final",
                          [2.2, 9.0, 2.2, 2.2]), (tmp_path / "evals/sm_single_s2_final",
                          [2.4, 2.4, 2.4, 2.4])):  # fmt: skip
        path = folder / "episodes.csv"
        pd.read_csv(path).assign(time_to_cross_s=times).to_csv(path, index=False)
    row = study.compare_against(tmp_path, tmp_path / "other", "sm", "single", "final", n=200)
    # episodes 0 and 2 succeed in both: (2.2 + 2.4) / 2 and 2.2 against 2.0; the 9.0 s of
    # episode 1 is a collision's and does not count
    assert row["median time to cross"] == "2.25 s vs 2.00 s"
    assert row["time change"].startswith("+12.5 % [")
    assert study.compare_against(tmp_path, tmp_path / "other", "mpc", "single", "final") is None

    moved = tmp_path / "evals" / "sm_single_s2_final" / "episodes.csv"
    pd.read_csv(moved).assign(episode=[4, 5, 6, 7]).to_csv(moved, index=False)
    with pytest.raises(RlmpcError, match="not the same"):
        study.compare(tmp_path, "single", "final")
    with pytest.raises(RlmpcError, match="not the same"):
        study.compare_against(tmp_path, tmp_path / "other", "sm", "single", "final")


def _fake_reproduce(root, scenario, evals: dict) -> None:
    """A `reproduce` folder with 4 test episodes: config.json, runs/, <evals key>/episodes.csv."""
    from rlmpc_sumo.config import to_dict
    from rlmpc_sumo.experiment.protocol import ReproduceConfig

    root.mkdir(parents=True)
    cfg = ReproduceConfig(seeds=(1,), scenarios=(scenario,), eval_episodes=4)
    (root / "config.json").write_text(json.dumps(to_dict(cfg)))
    for path, outcomes in evals.items():
        (root / path).mkdir(parents=True)
        if "/evals/" in f"/{path}":  # an agent's evaluation: its run is on disk
            run = path.rsplit("/", 1)[1].removesuffix("_final")
            (root / "runs" / run).mkdir(parents=True, exist_ok=True)
        frame = pd.DataFrame({"episode": range(4), "d_cross_m": [4.0, 4.0, 8.0, 8.0]})
        frame = frame.assign(n_cars=1, intentions="take_way", outcome=outcomes, n_decisions=10)
        frame = frame.assign(infeasible_masked=[0, 5, 0, 5], infeasible_all=[0, 0, 1, 0])
        frame.to_csv(root / path / "episodes.csv", index=False)


def test_mask_study_pairs_agents_trained_with_the_mask_with_those_masked_at_evaluation(tmp_path):
    study = mask
    s, c = "success", "collision"
    for scenario in ("single", "double"):
        base, trained = tmp_path / scenario / "base", tmp_path / scenario / "trained"
        _fake_reproduce(base, scenario, {
            f"evals/mpc_{scenario}_s1_final": [s, c, c, c],
            f"evals/sm_{scenario}_s1_final": [c, c, c, c],
            f"infeasible_mask/evals/mpc_{scenario}_s1_final": [s, s, c, c],
            f"infeasible_mask/baselines/mpc_{scenario}_take_way": [s, c, s, c],  # the rule
            f"infeasible_mask/baselines/mpc_{scenario}_random": [s, s, s, c],  # chance, masked
        })  # fmt: skip
        _fake_reproduce(trained, scenario, {
            f"evals/mpc_{scenario}_s1_final": [s, s, s, c],
            f"evals/mpc_{scenario}_s2_final": [s, s, s, s],
        })  # fmt: skip
    base, trained = tmp_path / "single" / "base", tmp_path / "single" / "trained"
    plain, with_trained = study.table(base, "final"), study.table(base, "final", trained)
    assert "MPC trained with the mask" not in set(plain["agent"])
    row = with_trained.set_index("agent").loc["MPC trained with the mask"]
    assert row["seeds"] == 2 and row["success_rate"] == 7 / 8
    assert row["success_minus_masked"] == 7 / 8 - 2 / 4
    assert row["success_minus_sm"] == 7 / 8 and row["success_minus_rule"] == 7 / 8 - 2 / 4
    assert row["success_minus_masked_lo"] <= row["success_minus_masked"]
    assert row["success_minus_random"] == 7 / 8 - 3 / 4
    masked = plain.set_index("agent").loc["MPC + infeasible mask"]
    assert masked["success_minus_random"] == 2 / 4 - 3 / 4
    assert (row["collisions_left"], row["collisions_unmasked"]) == (1, 0)  # episode 3: masked 5
    assert "| MPC trained with the mask | single | 2 | 0.875 [" in study.markdown(with_trained)
    assert (masked["collisions_left"], masked["collisions_unmasked"]) == (2, 1)  # episode 2
    shutil.copytree(base / "infeasible_mask", study.mask_root(base, "least_violation"))
    masked = study.table(base, "final", fallback="least_violation").set_index("agent")
    assert masked.loc["MPC + infeasible mask", "collisions_unmasked"] == 0  # the fallback acted
    assert masked.loc["MPC + infeasible mask", "success_minus_no_fallback"] == 0.0  # a copy
    assert "success_minus_no_fallback" not in study.table(base, "final").columns
    double = tmp_path / "double"
    per_dcross = study.dcross_table(double / "base", "final", double / "trained")
    assert per_dcross.set_index("d_cross_m")["MPC trained with the mask"].tolist() == [1.0, 0.75]
    shifted = trained / "evals/mpc_single_s2_final/episodes.csv"
    pd.read_csv(shifted).assign(episode=range(10, 14)).to_csv(shifted, index=False)
    with pytest.raises(RlmpcError, match="not the same episodes"):
        study.table(base, "final", trained)
    with pytest.raises(RlmpcError, match="not a `rlmpc-sumo reproduce` folder"):
        study.reproduce_config(tmp_path)


def test_table1_copies_each_cell_from_the_csv_that_made_it(tmp_path):
    """Table I of protocol v2: the agents' rows from reproduce's table.csv and convergence.csv,
    the mask's rows from each fallback's mask study table; without them, the four agent rows."""
    results = ROOT / "results" / "protocol_v2"
    rows = table1.rows(results)
    assert len(rows) == 16 and [r["scenario"] for r in rows] == ["single"] * 8 + ["double"] * 8
    sm = rows[0]
    assert (sm["agent"], sm["success"], sm["paper"], sm["ceiling"]) == (
        "SM",
        "0.940 [0.921, 0.957]",
        "0.961",
        "0.997",
    )
    assert sm["convergence"] == "7,000 [5,500-7,500] (paper 40,000)" and sm["runs"] == "3 x 300"
    fallback = rows[5]
    assert fallback["agent"] == "MPC + infeasible mask (evaluation only) + least-violation fallback"
    assert (fallback["success"], fallback["paper"], fallback["paper_ctr"]) == (
        "0.993 [0.988, 0.998]",
        "0.973",
        "0.45",
    )
    rule = rows[14]
    assert rule["agent"].startswith("no DQN: take way") and rule["success"].startswith("0.943")
    assert rule["paper"] == "-" and rule["runs"] == "1 x 300"
    assert table1.markdown(rows).count("\n") == 18  # header, rule, 16 rows
    for name in ("table.csv", "convergence.csv", "config.json"):
        shutil.copy(results / name, tmp_path / name)
    assert [r["agent"] for r in table1.rows(tmp_path)] == ["SM", "MPC", "SM", "MPC"]


def test_learning_speed_reads_finished_curves_at_the_budgets(tmp_path):
    study = learning_speed
    (tmp_path / "config.json").write_text(json.dumps({"episodes": 1000}))
    curves = {  # success after 500 and 1,000 episodes; n = 10^6 makes the binomial draws exact
        "sm_single_s1": [0.50, 0.80],
        "sm_single_s2": [0.60, 0.90],
        "mpc_single_s1": [0.75, 0.85],
        "mpc_single_s2": [0.75, 0.85],
        "mpc_single_s3": [0.10],  # unfinished: left out
    }
    for run, rates in curves.items():
        folder = tmp_path / "runs" / run
        folder.mkdir(parents=True)
        after = [500, 1000][: len(rates)]
        pd.DataFrame({"after_episodes": after, "n_episodes": 10**6, "success_rate": rates}).to_csv(
            folder / "evals.csv", index=False
        )
    table = study.rows(tmp_path, [500, 1000], n=400)
    assert [r["after episodes"] for r in table] == [
        "500",
        "1,000",
        "mean of the evaluations up to 1,000",
    ]
    assert all(r["seeds (sm, mpc)"] == "2, 2" for r in table)  # the unfinished run is not read
    numbers = lambda text: [float(x) for x in re.findall(r"[-+]?\d+\.\d+", text)]  # noqa: E731
    assert numbers(table[0]["SM success"]) == pytest.approx([0.55, 0.50, 0.60], abs=0.002)
    assert numbers(table[0]["MPC success"]) == pytest.approx([0.75, 0.75, 0.75], abs=0.002)
    assert numbers(table[0]["MPC - SM"]) == pytest.approx([0.20, 0.15, 0.25], abs=0.002)
    # over the curve: SM (0.65 + 0.75) / 2 = 0.70, MPC 0.80
    assert numbers(table[2]["MPC - SM"])[0] == pytest.approx(0.10)
    with pytest.raises(RlmpcError, match="no training evaluation after 700"):
        study.rows(tmp_path, [700], n=10)


SUBCOMMANDS = (
    "baselines",
    "compare",
    "failures",
    "learned",
    "learning-speed",
    "mask",
    "memory",
    "prediction",
    "quickstart",
    "rescore",
    "rules",
    "safety",
    "sumo-drivers",
    "table1",
    "transfer",
)


def test_analyze_help_lists_every_analysis(monkeypatch, capsys):
    code, out, _ = analyze(monkeypatch, capsys, "--help")
    commands = out.split("Commands:\n", 1)[1].splitlines()
    assert code == 0 and [line.split()[0] for line in commands] == list(SUBCOMMANDS)
    assert all(len(line.split()) > 2 and not line.endswith("...") for line in commands)
    assert "--force" in out and "--out" in out  # the rule of where they write


def test_table1_reproduces_the_committed_table_and_never_changes_a_file_unasked(
    tmp_path, monkeypatch, capsys
):
    committed = ROOT / "results" / "protocol_v3" / "table1_full.md"
    results, out = ROOT / "results" / "protocol_v3", tmp_path / "tmp"
    code, text, err = analyze(monkeypatch, capsys, "table1", "--results", results, "--out", out)
    ctr = f"{CTR_MEANING}\n"  # the table has a CTR column: its definition goes to stderr
    assert (
        code == 0 and text == committed.read_text() and err == f"wrote {out}/table1_full.md\n{ctr}"
    )
    assert (out / "table1_full.md").read_bytes() == committed.read_bytes()
    code, _, err = analyze(monkeypatch, capsys, "table1", "--results", results, "--out", out)
    assert code == 0 and err == f"unchanged {out}/table1_full.md\n{ctr}"
    (out / "table1_full.md").write_text("edited\n")
    code, _, err = analyze(monkeypatch, capsys, "table1", "--results", results, "--out", out)
    assert code == 2 and "--force" in err and err.count("\n") == 1
    assert (out / "table1_full.md").read_text() == "edited\n"
    args = ("table1", "--results", results, "--out", out, "--force")
    assert analyze(monkeypatch, capsys, *args)[0] == 0
    assert (out / "table1_full.md").read_bytes() == committed.read_bytes()
    code, text, err = analyze(monkeypatch, capsys, "table1", "--results", results)
    assert code == 0 and text == committed.read_text() and err == ctr  # print only


def test_compare_and_the_mask_tables_reproduce_the_committed_files():
    v3 = ROOT / "results" / "protocol_v3"
    text, files = compare.analyse(v3)
    assert files == {"compare_agents.md": (v3 / "compare_agents.md").read_text()} and text
    trained = ROOT / "results" / "confirm_mpc_mask"
    _, files = mask.study(v3, trained_with_mask=trained)  # every evaluation is on disk
    names = ("table_final.csv", "table_final.md", "dcross_final.csv")
    assert files == {
        f"infeasible_mask/{n}": (v3 / "infeasible_mask" / n).read_text() for n in names
    }


def test_a_missing_results_folder_is_one_line_and_exit_code_2(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "rlmpc_sumo.cli", "analyze", "table1", "--results", "missing"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == "error: missing does not exist or is not a folder: give a `rlmpc-sumo " \
        "reproduce` folder\n"  # fmt: skip


READS_RESULTS = [c for c in SUBCOMMANDS if c != "prediction"]  # prediction runs its own
# episodes (no --results; its bad input: tests/sumo/test_prediction_tracks.py)


@pytest.mark.parametrize("command", READS_RESULTS)
def test_every_analysis_names_a_missing_or_wrong_folder_in_one_line(
    command, tmp_path, monkeypatch, capsys
):
    for folder in (tmp_path / "missing", tmp_path):  # no folder; a folder without the files
        code, out, err = analyze(monkeypatch, capsys, command, "--results", folder)
        assert code == 2 and out == "" and err.startswith("error: ") and str(folder) in err
        assert err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_an_evaluation_without_its_episodes_is_one_message(tmp_path, monkeypatch, capsys):
    (tmp_path / "evals" / "sm_single_s1_final").mkdir(parents=True)
    for command in ("compare", "failures", "baselines"):
        code, _, err = analyze(monkeypatch, capsys, command, "--results", tmp_path)
        assert code == 2 and "sm_single_s1_final" in err and err.count("\n") == 1, err


def test_the_mask_study_writes_only_where_out_says(tmp_path, monkeypatch, capsys):
    """Without --out it only reads (and names what it would have to run); --out elsewhere gets
    a copy of the evaluations it reads and the tables; --out naming the results folder adds
    the tables there, and a table whose content would change needs --force."""
    s, c = "success", "collision"
    base, trained = tmp_path / "base", tmp_path / "trained"
    _fake_reproduce(base, "single", {
        "evals/mpc_single_s1_final": [s, c, c, c],
        "evals/sm_single_s1_final": [c, c, c, c],
        "infeasible_mask/evals/mpc_single_s1_final": [s, s, c, c],
        "infeasible_mask/baselines/mpc_single_take_way": [s, c, s, c],
        "infeasible_mask/baselines/mpc_single_random": [s, s, s, c],
    })  # fmt: skip
    _fake_reproduce(trained, "single", {"evals/mpc_single_s1_final": [s, s, s, c]})
    before = sorted(p.relative_to(base) for p in base.rglob("*"))
    code, _, err = analyze(monkeypatch, capsys, "mask", "--results", base)
    assert code == 2 and "infeasible_mask/baselines/mpc_single_random_nomask" in err
    assert "--out" in err and "--no-baselines" in err and err.count("\n") == 1
    code, text, err = analyze(monkeypatch, capsys, "mask", "--results", base, "--no-baselines")
    assert code == 0 and "| MPC + infeasible mask | single | 1 | 0.500 [" in text
    assert err == f"{CTR_MEANING}\n"  # the table's CTR column defined, on stderr
    other = tmp_path / "other"
    args = ("mask", "--results", base, "--no-baselines", "--out", other)
    code, copy_text, err = analyze(monkeypatch, capsys, *args)
    assert code == 0 and copy_text == text and err.count("wrote ") == 2  # no double crossing
    assert (other / "infeasible_mask" / "table_final.md").read_text() == text
    copied = other / "infeasible_mask" / "baselines" / "mpc_single_random" / "episodes.csv"
    assert copied.read_bytes() == (base / copied.relative_to(other)).read_bytes()
    assert sorted(p.relative_to(base) for p in base.rglob("*")) == before  # only read
    args = ("mask", "--results", base, "--no-baselines", "--out", base)
    assert analyze(monkeypatch, capsys, *args)[0] == 0
    table = base / "infeasible_mask" / "table_final.md"
    assert table.read_text() == text
    code, _, err = analyze(monkeypatch, capsys, *args, "--trained-with-mask", trained)
    assert code == 2 and "infeasible_mask/table_final.csv" in err and "--force" in err
    assert table.read_text() == text  # refused: nothing written
    code, new, _ = analyze(monkeypatch, capsys, *args, "--trained-with-mask", trained, "--force")
    assert code == 0 and table.read_text() == new and "| MPC trained with the mask |" in new
