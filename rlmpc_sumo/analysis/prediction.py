"""`rlmpc-sumo analyze prediction`: constant velocity beside the intention predictor on held-out
episodes (the default env, any scenario; the ego a random allowed action per decision).

Every car every 0.2 s (each decision) before it has left its zone is a sample. Reported:
- zone entry and exit time error against the look-ahead (the true time until the event, in
  0.5 s buckets; median and p95), the intention predictor's point estimate being its most
  likely mode (and, as a diagnostic, the mode of the true intention);
- coverage of the calibrated windows within the MPC horizon against 1 - delta, per intention
  and per horizon bucket (the true entry time), over the samples whose true occupancy within
  the horizon is known and not empty: constant velocity's window, the true intention's mode
  window (what each mode's calibration promises) and the union of the modes the MPC would
  bind (probability >= the threshold);
- the belief: accuracy, Brier score and log loss per intention and by the car's distance
  before its junction, and its reliability diagram.
The rate of decisions at which every allowed action is infeasible needs the predictor inside the
MPC; it is not measured here.
"""

import io
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from rlmpc_sumo.errors import ConfigError
from rlmpc_sumo.prediction import PredictionConfig, make_predictor
from rlmpc_sumo.prediction.batch import constant_velocity_times, intention_beliefs, intention_times
from rlmpc_sumo.prediction.calibration import covered, padded
from rlmpc_sumo.prediction.constant_velocity import NAME as CV
from rlmpc_sumo.prediction.dataset import Samples, build_samples
from rlmpc_sumo.prediction.fit import label_index
from rlmpc_sumo.prediction.fit_file import load_fit
from rlmpc_sumo.prediction.intention import INTENTIONS

LONG_HORIZON_S = 6.0  # [s] the entry/exit errors' rollouts (predictions never that far: capped)
BUCKET_S = 0.5  # [s] width of the look-ahead buckets
REPORT_AT_S = 2.0  # [s] the printed table's look-ahead


def record(scenario: str, episodes: int, seed: int) -> pd.DataFrame:
    """The cars' tracks of `episodes` episodes of the default env on `scenario`."""
    from rlmpc_sumo.presets import chosen_env
    from rlmpc_sumo.rollout.car_tracks import record_tracks
    from rlmpc_sumo.scenario.catalog import load_scenarios

    load_scenarios(scenario)  # a bad name or spec is one message before anything runs
    return record_tracks(replace(chosen_env(), scenario=scenario), episodes, seed)


def bucket(t_s: np.ndarray) -> np.ndarray:
    """[s] the centre of each time's look-ahead bucket (0, 0.5, 1.0, ...)."""
    return np.round(np.asarray(t_s) / BUCKET_S) * BUCKET_S


def point_times(fit, s: Samples, n_long: int) -> dict:
    """Entry and exit times [s] per predictor: constant velocity, the most likely mode, the
    true intention's mode; and the belief."""
    pred = make_predictor(PredictionConfig(model="intention"), fit)
    belief = intention_beliefs(pred, s)
    e_cv, x_cv = constant_velocity_times(s, n_long)
    e_in, x_in = intention_times(pred, s, n_long)
    rows, top, true = np.arange(len(s)), belief.argmax(axis=1), label_index(s)
    return {
        "belief": belief,
        CV: (e_cv, x_cv),
        "intention": (e_in[rows, top], x_in[rows, top]),
        "intention_true_mode": (e_in[rows, true], x_in[rows, true]),
        "modes": (e_in, x_in),
    }


def error_table(s: Samples, times: dict) -> pd.DataFrame:
    """Median and p95 absolute time error [s] per predictor, event and look-ahead bucket."""
    out = []
    for event, truth, col in (("entry", s.true_entry_s, 0), ("exit", s.true_exit_s, 1)):
        known = np.isfinite(truth) & (truth > 0) & (truth <= LONG_HORIZON_S)
        for name in (CV, "intention", "intention_true_mode"):
            pred = np.minimum(times[name][col], LONG_HORIZON_S)
            err = np.abs(pred - truth)
            frame = pd.DataFrame({"b": bucket(truth[known]), "e": err[known]})
            for b, g in frame.groupby("b"):
                out.append(
                    dict(predictor=name, event=event, lookahead_s=b, n=len(g),
                         median_s=g["e"].median(), p95_s=g["e"].quantile(0.95))
                )  # fmt: skip
    return pd.DataFrame(out)


def coverage_table(fit, s: Samples, times: dict, cfg: PredictionConfig, horizon_s: float):
    """Coverage of the calibrated windows within the horizon per intention and bucket."""
    keep = s.known_within(horizon_s)
    e_true, x_true = np.minimum(s.true_entry_s, horizon_s), np.minimum(s.true_exit_s, horizon_s)
    keep &= e_true < x_true
    labels = s.meta["intention"].to_numpy()
    windows = {}
    cal_cv = fit.calibration[CV]
    q = cal_cv.modes[CV].padding(cfg.delta)
    windows["constant_velocity"] = padded(*times[CV], q, horizon_s, cal_cv.scale_offset_s)
    windows["constant_velocity_raw"] = (np.minimum(times[CV][0], horizon_s), times[CV][1])
    cal = fit.calibration["intention"]
    e_in, x_in = times["modes"]
    mode_windows = [
        padded(e_in[:, m], x_in[:, m], cal.modes[n].padding(cfg.delta), horizon_s,
               cal.scale_offset_s)
        for m, n in enumerate(INTENTIONS)
    ]  # fmt: skip
    true = label_index(s)
    rows = np.arange(len(s))
    lo = np.stack([w[0] for w in mode_windows], axis=1)
    hi = np.stack([w[1] for w in mode_windows], axis=1)
    windows["intention_true_mode"] = (lo[rows, true], hi[rows, true])
    hits = {k: covered(*w, e_true, x_true, horizon_s) for k, w in windows.items()}
    bound = times["belief"] >= cfg.mode_threshold
    bound[rows, times["belief"].argmax(axis=1)] = True
    each = np.stack([covered(lo[:, m], hi[:, m], e_true, x_true, horizon_s) for m in range(3)], 1)
    hits["intention_bound_modes"] = (each & bound).any(axis=1)
    out = []
    b = np.minimum(bucket(e_true), bucket(horizon_s))
    for name, hit in hits.items():
        frame = pd.DataFrame({"intention": labels, "b": b, "hit": hit})[keep]
        for (intention, look), g in _groups(frame):
            out.append(
                dict(predictor=name, intention=intention, entry_lookahead_s=look, n=len(g),
                     coverage=g["hit"].mean(), target=1 - cfg.delta)
            )  # fmt: skip
    return pd.DataFrame(out)


def _groups(frame: pd.DataFrame):
    """(intention, bucket) groups with "all" for either: per intention, per bucket, overall."""
    yield ("all", "all"), frame
    for k, g in frame.groupby("intention"):
        yield (k, "all"), g
    for k, g in frame.groupby("b"):
        yield ("all", k), g
    for (i, k), g in frame.groupby(["intention", "b"]):
        yield (i, k), g


def belief_tables(s: Samples, belief: np.ndarray):
    """(per intention: n, accuracy, Brier, log loss; reliability: 10 bins of the predicted
    probability, pooled over the three intentions)."""
    true = label_index(s)
    onehot = np.eye(3)[true]
    brier = ((belief - onehot) ** 2).sum(axis=1)
    logloss = -np.log(np.maximum(belief[np.arange(len(s)), true], 1e-12))
    right = belief.argmax(axis=1) == true
    labels = s.meta["intention"].to_numpy()
    rows = []
    for name in ("all", *INTENTIONS):
        k = np.ones(len(s), bool) if name == "all" else labels == name
        if k.any():
            rows.append(dict(intention=name, n=int(k.sum()), accuracy=right[k].mean(),
                             brier=brier[k].mean(), log_loss=logloss[k].mean()))  # fmt: skip
    p, y = belief.ravel(), onehot.ravel()
    bins = np.minimum((p * 10).astype(int), 9)
    rel = (
        pd.DataFrame({"bin": bins, "p": p, "y": y})
        .groupby("bin")
        .agg(predicted=("p", "mean"), observed=("y", "mean"), n=("y", "size"))
    )
    rel.insert(0, "bin_low", rel.index / 10)
    return pd.DataFrame(rows), rel.reset_index(drop=True)


DISTANCE_EDGES_M = (-np.inf, 0.0, 5.0, 15.0, 30.0, np.inf)  # before the junction start


def belief_by_distance(s: Samples, belief: np.ndarray) -> pd.DataFrame:
    """Accuracy and Brier score of the belief by the car's distance before its junction start
    (far out every intention drives alike: the belief is the prior there)."""
    true = label_index(s)
    brier = ((belief - np.eye(3)[true]) ** 2).sum(axis=1)
    right = belief.argmax(axis=1) == true
    x = s.now[0] - s.junction_start_m
    rows = []
    for lo, hi in zip(DISTANCE_EDGES_M[:-1], DISTANCE_EDGES_M[1:], strict=True):
        k = (x >= lo) & (x < hi)
        if k.any():
            rows.append(dict(from_m=lo, to_m=hi, n=int(k.sum()), accuracy=right[k].mean(),
                             brier=brier[k].mean()))  # fmt: skip
    return pd.DataFrame(rows)


def summary_text(errors, coverage, belief, cfg, header: str, distance=None) -> str:
    """The printed table: the errors at REPORT_AT_S, coverage per intention, the belief."""
    lines = [header, "", f"zone entry / exit time error [s] at a {REPORT_AT_S:g} s look-ahead"]
    lines.append(f"{'predictor':<22}{'event':<7}{'n':>6}{'median':>9}{'p95':>8}")
    at = errors[np.isclose(errors["lookahead_s"], REPORT_AT_S)]
    for r in at.itertuples():
        lines.append(f"{r.predictor:<22}{r.event:<7}{r.n:>6}{r.median_s:>9.3f}{r.p95_s:>8.3f}")
    lines += ["", f"coverage of the windows within the horizon (target {1 - cfg.delta:.3f})"]
    lines.append(f"{'predictor':<26}" + "".join(f"{k:>11}" for k in ("all", *INTENTIONS)))
    overall = coverage[coverage["entry_lookahead_s"] == "all"]
    for name, g in overall.groupby("predictor", sort=False):
        cells = dict(zip(g["intention"], g["coverage"], strict=True))
        lines.append(
            f"{name:<26}"
            + "".join(f"{cells.get(k, math.nan):>11.3f}" for k in ("all", *INTENTIONS))
        )
    lines += ["", "belief (intention predictor)"]
    lines.append(f"{'intention':<11}{'n':>7}{'accuracy':>10}{'brier':>8}{'log loss':>10}")
    for r in belief.itertuples():
        lines.append(
            f"{r.intention:<11}{r.n:>7}{r.accuracy:>10.3f}{r.brier:>8.3f}{r.log_loss:>10.3f}"
        )
    if distance is not None:
        lines += ["", "belief by distance before the junction start [m]"]
        lines.append(f"{'from':>6}{'to':>6}{'n':>7}{'accuracy':>10}{'brier':>8}")
        for r in distance.itertuples():
            lines.append(f"{r.from_m:>6g}{r.to_m:>6g}{r.n:>7}{r.accuracy:>10.3f}{r.brier:>8.3f}")
    return "\n".join(lines) + "\n"


def figure_png(errors, coverage, reliability, cfg: PredictionConfig) -> bytes:
    """Coverage against the horizon; entry error against the look-ahead; reliability."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    cov = coverage[(coverage["intention"] == "all") & (coverage["entry_lookahead_s"] != "all")]
    for name, g in cov.groupby("predictor", sort=False):
        ax[0].plot(g["entry_lookahead_s"].astype(float), g["coverage"], "o-", label=name)
    ax[0].axhline(1 - cfg.delta, color="k", ls=":", label="1 - delta")
    ax[0].set(xlabel="true zone entry ahead [s]", ylabel="coverage", title="calibrated windows")
    ax[0].legend(fontsize=7)
    ent = errors[(errors["event"] == "entry") & (errors["predictor"] != "intention_true_mode")]
    for name, g in ent.groupby("predictor", sort=False):
        line = ax[1].plot(g["lookahead_s"], g["median_s"], "o-", label=f"{name} median")
        ax[1].plot(g["lookahead_s"], g["p95_s"], "s--", color=line[0].get_color(), label="p95")
    ax[1].set(xlabel="true zone entry ahead [s]", ylabel="|entry time error| [s]",
              title="time-of-arrival error")  # fmt: skip
    ax[1].legend(fontsize=7)
    ax[2].plot([0, 1], [0, 1], "k:")
    ax[2].plot(reliability["predicted"], reliability["observed"], "o-")
    ax[2].set(
        xlabel="predicted probability", ylabel="observed frequency", title="belief reliability"
    )
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def analyse(scenario: str, episodes: int, seed: int, cfg: PredictionConfig, tracks=None):
    """(printed text, {file name: text}, figure PNG bytes) of the analysis."""
    from rlmpc_sumo.presets import chosen_env

    fit = load_fit(cfg.fit_file)
    tracks = record(scenario, episodes, seed) if tracks is None else tracks
    if tracks.empty:
        raise ConfigError(f"no background car in {episodes} episode(s) of {scenario}")
    s = build_samples(tracks, cfg.history_s)
    mpc = chosen_env().mpc
    horizon_s = mpc.horizon * s.dt_s
    times = point_times(fit, s, math.ceil(LONG_HORIZON_S / s.dt_s))
    errors = error_table(s, times)
    coverage = coverage_table(fit, s, times, cfg, horizon_s)
    belief, reliability = belief_tables(s, times["belief"])
    distance = belief_by_distance(s, times["belief"])
    header = (
        f"prediction on {scenario}: {episodes} episodes (seed {seed}), {len(s)} samples of "
        f"{tracks.groupby(['episode', 'car']).ngroups} cars; horizon {horizon_s:.2f} s, "
        f"delta {cfg.delta}, mode threshold {cfg.mode_threshold}"
    )
    text = summary_text(errors, coverage, belief, cfg, header, distance)
    files = {
        "summary.txt": text,
        "errors.csv": errors.to_csv(index=False, float_format="%.4f"),
        "coverage.csv": coverage.to_csv(index=False, float_format="%.4f"),
        "belief.csv": belief.to_csv(index=False, float_format="%.4f"),
        "reliability.csv": reliability.to_csv(index=False, float_format="%.4f"),
        "belief_distance.csv": distance.to_csv(index=False, float_format="%.4f"),
    }
    return text, files, figure_png(errors, coverage, reliability, cfg)


def write_figure(out: Path, png: bytes, force: bool) -> Path:
    path = Path(out) / "prediction.png"
    if path.exists() and not force and path.read_bytes() != png:
        raise ConfigError(f"{path} exists with another figure; give --force to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
    return path
