"""Named out-of-distribution test sets: each a change of the evaluation's env only (the
traffic, or the scenario), never of the agent. `rlmpc-sumo evaluate --test-set NAME`.

"Training" below is the distribution every committed agent was trained on (TrafficConfig's
defaults, the paper's ranges): 1-4 cars, spawn speeds 10-30 m/s, intentions a third each,
crossings at the paper's spacings (4, 8, 12, 25, 30, 40 m)."""

from dataclasses import dataclass, replace

from rlmpc_sumo.errors import ConfigError


@dataclass(frozen=True)
class EvaluationSet:
    """One named test set."""

    description: str  # what differs from training, for the records
    traffic: dict  # TrafficConfig fields that change
    scenario: dict  # training scenario -> the one to test on (empty: the training one)


_DOUBLE = {"double": "double_between"}
TEST_SETS: dict[str, EvaluationSet] = {
    "in_distribution": EvaluationSet("the training distribution", {}, {}),
    "fast": EvaluationSet(
        "background cars 30 % faster: spawn speeds 13-39 m/s (training 10-30)",
        {"spawn_speed_mps": (13.0, 39.0)},
        {},
    ),
    "dense": EvaluationSet(
        "four background cars in every episode (training 1-4)", {"min_cars": 4}, {}
    ),
    "aggressive": EvaluationSet(
        "intentions 60 % take way, 20 % give way, 20 % cautious (training a third each)",
        {"intention_weights": (3.0, 1.0, 1.0)},
        {},
    ),
    "spacing": EvaluationSet(
        "double crossings 6, 18 or 35 m apart, between the trained spacings (family "
        "double_between); double-crossing agents only",
        {},
        _DOUBLE,
    ),
    "triple": EvaluationSet(
        "three crossings 12 m apart (triple_d12), one more than trained; double-crossing "
        "agents only",
        {},
        {"double": "triple_d12"},
    ),
    "sumo_drivers": EvaluationSet(
        "SUMO's own drivers (Krauss car following, its junction model, sigma 0.5) drive the "
        "background cars from the spawns of training (traffic.model = 'sumo')",
        {"model": "sumo"},
        {},
    ),
    "sumo_impatient": EvaluationSet(
        "SUMO's drivers as in sumo_drivers, impatient: impatience 1 (they force their way "
        "in after waiting) and jmTimegapMinor 0.5 s (half SUMO's gap before crossing a car "
        "with priority)",
        {"model": "sumo", "driver": {"impatience": 1.0, "jmTimegapMinor": 0.5}},
        {},
    ),
}


def sets_for(scenario: str, sumo_drivers: bool = True) -> list[str]:
    """The test sets that apply to an agent trained on `scenario` (without those of SUMO's
    drivers unless `sumo_drivers`)."""
    return [
        n
        for n, t in TEST_SETS.items()
        if (not t.scenario or scenario in t.scenario)
        and (sumo_drivers or t.traffic.get("model") != "sumo")
    ]


def apply_test_set(cfg, name: str):
    """`cfg`, an EnvConfig (the agent's training env), changed as test set `name` says (this
    layer sits below the env: it changes the config without importing it)."""
    if name not in TEST_SETS:
        raise ConfigError(f"unknown test set {name!r}; choose one of {', '.join(TEST_SETS)}")
    test = TEST_SETS[name]
    if test.scenario and cfg.scenario not in test.scenario:
        raise ConfigError(
            f"test set {name!r} is for agents trained on {', '.join(test.scenario)}; this one "
            f"was trained on {cfg.scenario!r} (sets for it: {', '.join(sets_for(cfg.scenario))})"
        )
    scenario = test.scenario.get(cfg.scenario, cfg.scenario)
    return replace(cfg, scenario=scenario, traffic=replace(cfg.traffic, **test.traffic))
