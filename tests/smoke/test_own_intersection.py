"""Your own intersection end to end: a network nobody here generated (netconvert from an
OpenStreetMap file this test writes: two-lane skewed approaches and a traffic light), and the
committed examples, each prepared, simulated with the MPC ego and random actions, and trained
briefly, through the command line."""

import subprocess

import pandas as pd
import pytest
import sumolib
from own_networks import forced_encounters

from rlmpc_sumo.scenario.catalog import load_scenario
from rlmpc_sumo.scenario.spec import SCENARIO_DIR

EXAMPLES = SCENARIO_DIR / "examples"

# two four-lane primary roads (two lanes each way) crossing at about 57 degrees, signalised
OSM = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6" generator="rlmpc-sumo test">
  <bounds minlat="48.9990" minlon="8.9980" maxlat="49.0010" maxlon="9.0020"/>
  <node id="1" lat="49.0000" lon="8.9980" version="1"/>
  <node id="2" lat="49.0000" lon="9.0000" version="1"><tag k="highway" v="traffic_signals"/></node>
  <node id="3" lat="49.0000" lon="9.0020" version="1"/>
  <node id="4" lat="48.9990" lon="8.9990" version="1"/>
  <node id="5" lat="49.0010" lon="9.0010" version="1"/>
  <way id="10" version="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/>
    <tag k="highway" v="primary"/><tag k="lanes" v="4"/><tag k="maxspeed" v="50"/></way>
  <way id="20" version="1"><nd ref="4"/><nd ref="2"/><nd ref="5"/>
    <tag k="highway" v="primary"/><tag k="lanes" v="4"/><tag k="maxspeed" v="50"/></way>
</osm>
"""

SPEC = """name = "osm_x"
[network]
file = "osm_x.net.xml"
[ego]
route = ["10#0", "10#1"]
[[traffic]]
route = ["20#0", "20#1"]
[[traffic]]
route = ["-20#1", "-20#0"]
"""


@pytest.fixture(scope="module")
def osm_spec(tmp_path_factory):
    folder = tmp_path_factory.mktemp("osm")
    (folder / "x.osm").write_text(OSM)
    netconvert = sumolib.checkBinary("netconvert")
    cmd = [netconvert, "--osm-files", "x.osm", "-o", "osm_x.net.xml", "--no-turnarounds"]
    subprocess.run(cmd, cwd=folder, check=True, capture_output=True)
    (folder / "osm_x.toml").write_text(SPEC)
    return folder / "osm_x.toml"


def check_episodes(out, n):
    ep = pd.read_csv(out / "episodes.csv")
    assert len(ep) == n and set(ep["outcome"]) <= {"success", "collision", "timeout"}
    assert (ep.loc[ep.outcome == "collision", "min_gap_m"] < 0).all()
    assert (ep.loc[ep.outcome != "collision", "min_gap_m"] > 0).all()
    assert (ep["collision_python"] >= ep["collision_sumo"]).all()  # SUMO's hits are Python's
    return ep


def test_an_openstreetmap_junction_is_prepared_simulated_and_trained(
    tmp_path, osm_spec, rlmpc_main
):
    net = sumolib.net.readNet(str(osm_spec.with_suffix(".net.xml")))
    assert net.getTrafficLights() and net.getEdge("10#0").getLaneNumber() == 2
    prepared = rlmpc_main("scenarios", "generate", osm_spec)
    assert prepared.returncode == 0, prepared.stderr
    assert "traffic lights 2: switched off" in prepared.stdout
    assert prepared.stdout.count("crossing ") == 2
    sim = rlmpc_main(
        "simulate", "--scenario", osm_spec, "--ego", "mpc", "--action", "random",
        "--episodes", 12, "--out", tmp_path / "sim",
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    ep = check_episodes(tmp_path / "sim", 12)
    assert (ep["outcome"] == "collision").any() and (ep["outcome"] == "success").any()
    # SUMO reports no overlap the rectangles miss; on this junction it misses many they see
    # (both cars on internal lanes: docs/design.md, "Your own intersection")
    reports = forced_encounters(load_scenario(str(osm_spec))[1], 40)
    assert len(reports) >= 35 and max(gap for lag, gap in reports if lag is not None) < 0.01
    assert [lag for lag, _ in reports].count(0) >= 0.4 * len(reports)
    train = rlmpc_main(
        "train", "--scenario", osm_spec, "--episodes", 30, "--eval-every", 30,
        "--eval-episodes", 5, "--workers", 1, "--out", tmp_path / "run",
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    assert len(pd.read_csv(tmp_path / "run" / "train_episodes.csv")) == 30


@pytest.mark.parametrize("example", ["tjunction_left", "skewed_60", "fourway_2lane"])
def test_each_example_simulates_and_trains(tmp_path, example, rlmpc_main):
    spec = EXAMPLES / f"{example}.toml"
    sim = rlmpc_main(
        "simulate", "--scenario", spec, "--ego", "mpc", "--action", "random",
        "--episodes", 6, "--out", tmp_path / "sim",
    )  # fmt: skip
    assert sim.returncode == 0, sim.stderr
    check_episodes(tmp_path / "sim", 6)
    train = rlmpc_main(
        "train", "--scenario", spec, "--episodes", 4, "--eval-every", 4, "--eval-episodes", 2,
        "--workers", 1, "--out", tmp_path / "run",
    )  # fmt: skip
    assert train.returncode == 0, train.stderr
    if example == "tjunction_left":  # the trained checkpoint: evaluate and replay take it
        checkpoint = tmp_path / "run" / "checkpoints" / "final.pt"
        done = rlmpc_main("evaluate", "--checkpoint", checkpoint, "--episodes", 3,
                          "--out", tmp_path / "eval")  # fmt: skip
        assert done.returncode == 0, done.stderr
        check_episodes(tmp_path / "eval", 3)
        done = rlmpc_main("replay", "--checkpoint", checkpoint, "--episode", 1,
                          "--out", tmp_path / "replay")  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert (tmp_path / "replay" / "episode.gif").stat().st_size > 10_000


def test_scenarios_list_names_the_examples(rlmpc_main):
    listed = rlmpc_main("scenarios", "list").stdout
    for example in ("tjunction_left", "skewed_60", "fourway_2lane"):
        assert f"examples/{example}.toml" in listed


def test_committed_examples_regenerate_unchanged(tmp_path, rlmpc_main):
    """The prepared example folders are what `scenarios generate` writes from their specs."""
    for example in ("tjunction_left", "skewed_60", "fourway_2lane"):
        spec = EXAMPLES / f"{example}.toml"
        done = rlmpc_main("scenarios", "generate", spec, "--out", tmp_path)
        assert done.returncode == 0, done.stderr
        for committed in sorted((EXAMPLES / example).iterdir()):
            assert (tmp_path / example / committed.name).read_bytes() == committed.read_bytes()


def test_reproduce_takes_a_spec_path_and_names_folders_by_its_stem(tmp_path, rlmpc_main):
    spec = EXAMPLES / "skewed_60.toml"
    done = rlmpc_main(
        "reproduce", "--out", tmp_path / "r", "--controllers", "sm", "--seeds", "1",
        "--episodes", 4, "--eval-every", 4, "--eval-episodes", 3, "--scenarios", spec,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "r" / "runs" / "sm_skewed_60_s1" / "checkpoints" / "final.pt").is_file()
    assert (tmp_path / "r" / "baselines" / "sm_skewed_60_take_way" / "episodes.csv").is_file()
    table = pd.read_csv(tmp_path / "r" / "table.csv")
    assert len(table) == 2 + 6
    for row in table.itertuples():  # its 3 test episodes' outcome shares (4 decimals)
        run = f"evals/sm_skewed_60_s1_{row.checkpoint}"
        base = f"baselines/sm_skewed_60_{row.checkpoint.removeprefix('always ')}"
        ep = pd.read_csv(tmp_path / "r" / (run if row.seeds else base) / "episodes.csv")
        assert row.episodes == len(ep) == 3
        for k in ("success", "collision", "timeout"):
            assert getattr(row, f"{k}_rate") == round((ep["outcome"] == k).sum() / 3, 4)
