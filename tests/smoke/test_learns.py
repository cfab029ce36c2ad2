"""The pipeline learns: a short DQN run of the real trainer beats the fixed action its untrained
network plays, on the same evaluation episodes (CI's check; the long ones are marked slow).

The run's first evaluation comes before any learner update, so evals.csv holds the untrained
network's score beside the trained one's, on the same 100 episodes (the fixed evaluation seeds).
Seed 6's untrained network always gives way (0.42 on these episodes); 40 episodes of learning
teach it to take the way where that pays: 0.68. The same config from other seeds ends at
0.63-0.70 (seeds 2, 4, 5, 7, 9: 0.68, 0.67, 0.64, 0.63, 0.66), always 0.21-0.28 above always give
way. What it does not show: an improvement on always take way (0.74 here, the best fixed
action): seeds 1 and 3 start close to it (0.74, 0.75) and end below (0.66, 0.70); beating it
takes ~1,000-1,500 episodes (results/ablations/), too long for CI.
"""

from dataclasses import replace

import pandas as pd
from envs import env_before_issue_46

from rlmpc_sumo.agent.network import QNetConfig
from rlmpc_sumo.train.trainer import TrainConfig, chosen_dqn, train

SEED = 6  # its untrained network always gives way (asserted below)
HALF = 40  # episodes of exploration before learning starts, then as many with learning


def learning_config() -> TrainConfig:
    """SM ego, single crossing, one small network; learning starts after the first evaluation
    (no HALF-episode prefix of this seed reaches 1,000 transitions), then 2 updates a decision
    with a faster lr and target sync than the default's."""
    return TrainConfig(
        episodes=2 * HALF,
        seed=SEED,
        workers=1,
        episodes_per_worker=4,
        eval_every=HALF,
        eval_episodes=100,
        checkpoint_every=2 * HALF,
        eval_fixed_actions=("give_way",),
        env=env_before_issue_46(scenario="single", controller="sm"),  # as measured
        dqn=replace(
            chosen_dqn(),
            learning_starts=1000,
            epsilon_decay_episodes=HALF,
            updates_per_decision=2.0,
            target_update_every=250,
            lr=1e-3,
            lr_decay_episodes=0,
        ),
        net=QNetConfig(hidden_1=32, hidden_2=32, hidden_3=32, lstm_size=32, ensemble_size=1),
    )


def test_a_short_run_beats_the_fixed_action_its_untrained_network_plays(tmp_path):
    train(learning_config(), tmp_path / "run", show_progress=False)
    rows = pd.read_csv(tmp_path / "run" / "train_episodes.csv")
    evals = pd.read_csv(tmp_path / "run" / "evals.csv").set_index("after_episodes")
    give_way = pd.read_csv(tmp_path / "run" / "eval_fixed_actions.csv")["give_way"]
    untrained, trained = evals.loc[HALF], evals.loc[2 * HALF]

    # the first evaluation scored the untrained network, and it played always give way
    assert rows.loc[HALF - 1, "updates"] == 0 and rows["updates"].iloc[-1] > 500
    assert untrained["switches_mean"] == 0
    for outcome in ("success", "collision", "timeout"):
        assert untrained[f"{outcome}_rate"] == (give_way == outcome).mean(), outcome

    # learned: the 95 % intervals (Wilson, 100 episodes) are apart, by more than noise on
    # that many episodes explains (measured 0.68, lower bound 0.583 against 0.518), and the
    # greedy policy is no fixed action (measured 3.4 switches an episode)
    assert trained["success_rate"] >= untrained["success_rate"] + 0.2, trained
    assert trained["success_rate_lo"] > untrained["success_rate_hi"], trained
    assert trained["switches_mean"] >= 1.0, trained
