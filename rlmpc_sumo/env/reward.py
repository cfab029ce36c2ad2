"""Reward (paper, "Reward function tuning"), with the reading of its shaping term.

Terminal: +1 success, -1 collision, +0.5 timeout (paper's table). Shaping on every decision:

    r_t = -(alpha * p_crash + beta * p_comf) * dt_decision / tau_m,   alpha + beta = 1

The paper writes f = alpha p_crash tau_m/(tau - t_pred) + beta p_comf tau_m/tau and says rewards
are scaled with tau_m to keep the episode total in [-2, 1]. Read literally f is positive for a
predicted crash and unbounded as tau -> t_pred or tau -> 0, so it cannot keep that bound. We
keep its intent: a penalty, scaled by the episode timeout, whose sum over a whole episode is at
most alpha + beta = 1 in magnitude (the shaped time never exceeds tau_m). With the terminal
reward in [-1, 1], the episode total lies in [-2, 1] (tested; a switch cost, below, lowers the
lower bound by its value per switch). p_crash and p_comf of a decision
are the maximum and the mean over its control steps. The SM agent has no plan: its shaping is 0.

Beyond the paper (`switch_cost`, 0 by default): a decision whose executed action differs from
the previous decision's costs this much (the env applies it). It asks the learner to commit:
greedy policies otherwise switch 6-9 times per episode on Q gaps of a few hundredths
(docs/learner.md). Pair it with `ObservationConfig.previous_action`, so the cost is a function
of the observed state.
"""

from dataclasses import dataclass

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.sim.cosim import Outcome


@dataclass
class RewardConfig:
    """Terminal rewards and shaping weights."""

    success: float = 1.0  # paper
    collision: float = -1.0  # paper
    timeout: float = 0.5  # paper
    alpha_crash: float = 0.5  # weight of p_crash (paper: alpha + beta = 1; split is a stand-in)
    beta_comfort: float = 0.5  # weight of p_comf
    invalid_action: float = -0.1  # added when a masked action is replaced by take way (Tram
    # 2018 penalise it; the value is a stand-in)
    switch_cost: float = 0.0  # subtracted when the executed action changes between decisions
    # (beyond the paper; 0: the paper's reward)

    def __post_init__(self):
        if (
            abs(self.alpha_crash + self.beta_comfort - 1.0) > 1e-9
            or min(self.alpha_crash, self.beta_comfort) < 0
        ):
            raise ConfigError(
                "reward weights need alpha, beta >= 0 and alpha + beta = 1, got "
                f"{self.alpha_crash} + {self.beta_comfort}"
            )
        if not 0.0 <= self.switch_cost <= 1.0:
            raise ConfigError(f"reward.switch_cost must be in [0, 1], got {self.switch_cost}")


def terminal_reward(cfg: RewardConfig, outcome: Outcome) -> float:
    return {
        Outcome.SUCCESS: cfg.success,
        Outcome.COLLISION: cfg.collision,
        Outcome.TIMEOUT: cfg.timeout,
    }.get(outcome, 0.0)


def shaping_reward(
    cfg: RewardConfig, p_crash: float, p_comf: float, duration_s: float, timeout_s: float
) -> float:
    return -(cfg.alpha_crash * p_crash + cfg.beta_comfort * p_comf) * duration_s / timeout_s
