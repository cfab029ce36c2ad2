"""Scenario spec -> SUMO files (.nod/.edg/.con/.rou.xml, .net.xml via netconvert, .sumocfg).

Design choices, each pinned by a test:
- crossing nodes are `priority` junctions (an `unregulated` one never reports collisions) with
  radius 0, so the junction is exactly the square where the two lanes overlap;
- only straight connections exist (no turns), so each junction has exactly two internal lanes;
- one-way edges with spreadType="center" put the lane on the node line (y = 0 for the ego).
Output is deterministic: netconvert runs in the output folder on relative names, and the
timestamp line of its header comment is removed.
"""

import json
import re
import subprocess
from pathlib import Path

import sumolib

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.geometry import measure_geometry
from rlmpc_sumo.scenario.names import (
    VTYPE_ID,
    crossing_edges,
    ego_edges,
    scenario_files,
    staged_folder,
)
from rlmpc_sumo.scenario.spec import ScenarioSpec, spec_record
from rlmpc_sumo.vehicle.dimensions import CAR_LENGTH_M, CAR_WIDTH_M


def _nodes_xml(spec: ScenarioSpec) -> str:
    ego = spec.ego
    last = spec.crossings[-1].offset_m
    rows = [f'  <node id="ego_start" x="{-ego.approach_m}" y="0.0" type="dead_end"/>']
    for i, c in enumerate(spec.crossings):
        sign = -1.0 if c.from_side == "right" else 1.0  # traffic from the right starts south
        rows.append(f'  <node id="c{i}" x="{c.offset_m}" y="0.0" type="priority" radius="0"/>')
        rows.append(
            f'  <node id="x{i}_start" x="{c.offset_m}" y="{sign * c.approach_m}" type="dead_end"/>'
        )
        rows.append(
            f'  <node id="x{i}_end" x="{c.offset_m}" y="{-sign * c.exit_m}" type="dead_end"/>'
        )
    rows.append(f'  <node id="ego_end" x="{last + ego.exit_m}" y="0.0" type="dead_end"/>')
    return "<nodes>\n" + "\n".join(rows) + "\n</nodes>\n"


def _edge(edge_id: str, src: str, dst: str, width: float, speed: float, prio: int) -> str:
    return (
        f'  <edge id="{edge_id}" from="{src}" to="{dst}" numLanes="1" speed="{speed}" '
        f'width="{width}" spreadType="center" priority="{prio}"/>'
    )


def _edges_xml(spec: ScenarioSpec) -> str:
    ego = spec.ego
    chain = ["ego_start"] + [f"c{i}" for i in range(len(spec.crossings))] + ["ego_end"]
    rows = [
        _edge(e, chain[i], chain[i + 1], ego.lane_width_m, ego.speed_limit_mps, 2)
        for i, e in enumerate(ego_edges(spec))
    ]
    for i, c in enumerate(spec.crossings):
        e_in, e_out = crossing_edges(i)
        rows.append(_edge(e_in, f"x{i}_start", f"c{i}", c.lane_width_m, c.speed_limit_mps, 1))
        rows.append(_edge(e_out, f"c{i}", f"x{i}_end", c.lane_width_m, c.speed_limit_mps, 1))
    return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"


def _connections_xml(spec: ScenarioSpec) -> str:
    pairs = list(zip(ego_edges(spec)[:-1], ego_edges(spec)[1:], strict=True))
    pairs += [tuple(crossing_edges(i)) for i in range(len(spec.crossings))]
    rows = [f'  <connection from="{a}" to="{b}"/>' for a, b in pairs]
    return "<connections>\n" + "\n".join(rows) + "\n</connections>\n"


def routes_xml(ego: list[str], crossings: list[list[str]], box_shape: bool = False) -> str:
    """The vehicle type, `ego_route` and one `x{i}_route` per crossing road (edge ids).
    `box_shape`: SUMO's collision polygon is the car's rectangle (own networks; see below)."""
    # High limits: the vType must never cap the speeds Python commands. SUMO's default
    # passenger shape cuts the corners of its junction collision polygon (an octagon); a shape
    # outside the passenger family makes it the 4 x 2 m rectangle the Python check uses.
    shape = ' guiShape="evehicle"' if box_shape else ""
    rows = [
        f'  <vType id="{VTYPE_ID}" length="{CAR_LENGTH_M}" width="{CAR_WIDTH_M}" '
        f'minGap="0.0" maxSpeed="60" accel="50" decel="50" emergencyDecel="50" sigma="0"{shape}/>',
        f'  <route id="ego_route" edges="{" ".join(ego)}"/>',
    ]
    rows += [f'  <route id="x{i}_route" edges="{" ".join(e)}"/>' for i, e in enumerate(crossings)]
    return "<routes>\n" + "\n".join(rows) + "\n</routes>\n"


def sumocfg_xml(name: str) -> str:
    return f"""<configuration>
  <input>
    <net-file value="{name}.net.xml"/>
    <route-files value="{name}.rou.xml"/>
  </input>
</configuration>
"""


def generate_network(spec: ScenarioSpec, folder: Path) -> dict[str, Path]:
    """Write all SUMO files for `spec` into `folder` (created), and `NAME.spec.json`, the spec
    they were made from (a stale network is then recognised); atomic: all or nothing."""
    with staged_folder(folder) as tmp:
        files = scenario_files(spec.name, tmp)
        files["nod.xml"].write_text(_nodes_xml(spec))
        files["edg.xml"].write_text(_edges_xml(spec))
        files["con.xml"].write_text(_connections_xml(spec))
        crossings = [crossing_edges(i) for i in range(len(spec.crossings))]
        files["rou.xml"].write_text(routes_xml(ego_edges(spec), crossings))
        files["sumocfg"].write_text(sumocfg_xml(spec.name))
        _run_netconvert(spec.name, tmp)
        files["spec.json"].write_text(json.dumps(spec_record(spec), indent=2) + "\n")
        measure_geometry(spec, tmp)  # a network SUMO built differently never replaces one
    return scenario_files(spec.name, folder)


def _run_netconvert(name: str, folder: Path) -> None:
    cmd = [
        sumolib.checkBinary("netconvert"),
        "-n",
        f"{name}.nod.xml",
        "-e",
        f"{name}.edg.xml",
        "-x",
        f"{name}.con.xml",
        "-o",
        f"{name}.net.xml",
        "--no-turnarounds",
        "--offset.disable-normalization",
        "--no-warnings",
    ]
    result = subprocess.run(cmd, cwd=folder, capture_output=True, text=True)
    if result.returncode != 0:
        raise ScenarioError(f"netconvert failed for scenario {name!r}:\n{result.stderr.strip()}")
    net = folder / f"{name}.net.xml"
    text = re.sub(
        r"<!-- generated on [^\n]*\n",
        "<!-- generated by Eclipse SUMO netconvert\n",
        net.read_text(),
        count=1,
    )
    net.write_text(text)
