"""Own networks for tests: forced encounters (SUMO's junction collision check against the
Python oriented-rectangle check on the same episodes: tests/sumo/test_own_network.py,
tests/smoke/test_own_intersection.py), and a crossing whose approaches are chains of short
edges (tests/sumo/test_multi_edge_spawn.py)."""

import math
import subprocess

import numpy as np
import sumolib

from rlmpc_sumo.sim.collision import box_gap_m
from rlmpc_sumo.sim.cosim import CoSimulation, Outcome
from rlmpc_sumo.sim.traffic import BackgroundCar, Intention
from rlmpc_sumo.vehicle.kinematics import EgoState


def forced_encounters(geo, n, seed=0):
    """(SUMO's lag in steps behind Python's first overlap or None, Python's gap [m] when SUMO
    first reports) for n encounters timed to collide, each crossing in turn."""
    sim = CoSimulation(geo)
    rng = np.random.default_rng(seed)
    out = []
    try:
        for k in range(n):
            c = geo.crossings[k % len(geo.crossings)]
            ve, vc = rng.uniform(4, 14, 2)
            de = rng.uniform(15, 30)
            dc = vc * de / ve + rng.uniform(-4, 4)  # both reach the point at about one time
            car = BackgroundCar("car0", c, Intention.TAKE_WAY, c.p_cross_own_m - dc, vc, vc, dc)
            sim.reset(rng, ego_state=EgoState(c.p_cross_ego_m - de, ve, 0.0), cars=[car])
            while sim.step(0.0) is Outcome.RUNNING:
                pass
            if sim.outcome is Outcome.COLLISION:
                out.append(_sumo_report(sim, c, ve, vc))
    finally:
        sim.close()
    return out


def _sumo_report(sim, crossing, ve, vc):
    """(steps until SUMO reports the overlap, None beyond 29; Python's gap [m] then), driving
    on at the same speeds after the episode's end."""
    pe, pc = sim.ego.state.position_m, sim.cars[0].position_m
    reported = sim.collision_sumo
    for lag in range(30):
        if reported:
            return lag, box_gap_m(sim.geometry.ego_path.box(pe), crossing.path.box(pc))
        pe, pc = pe + ve * sim.dt_s, pc + vc * sim.dt_s
        sim.session.set_speed("ego", ve)
        sim.session.set_speed("car0", vc)
        sim.session.step()
        reported = bool(sim.session.collisions())
    return None, math.nan


def short_edge_crossing(folder, ego_m=(35, 35, 35), traffic_m=(35, 35, 35), bend_m=15.0):
    """A right-angle crossing of two one-lane roads whose approaches are chains of short edges
    (lengths [m] from the far end; the ego comes from the south as s0, s1, ..., the traffic
    from the west as w0, w1, ...; both leave on one 60 m edge), built by netconvert into
    `folder`. The traffic approach's far node is moved bend_m sideways: w0 is bent into w1,
    an internal lane of some length (straight joints get 0.1 m ones). Returns the spec path."""
    folder.mkdir(parents=True, exist_ok=True)
    nodes, edges = ['<node id="J" x="0" y="0" type="priority"/>'], []
    for road, lengths, axis in (("s", ego_m, (0, -1)), ("w", traffic_m, (-1, 0))):
        ahead = np.cumsum(lengths[::-1])[::-1]  # distance of each edge's start to J
        for k, d in enumerate(ahead):
            side = bend_m if road == "w" and k == 0 else 0.0
            nodes.append(f'<node id="{road}{k}" x="{axis[0] * d}" y="{axis[1] * d - side}"/>')
            to = f"{road}{k + 1}" if k + 1 < len(lengths) else "J"
            edges.append(f'<edge id="{road}{k}" from="{road}{k}" to="{to}" numLanes="1"/>')
    nodes += ['<node id="N" x="0" y="60"/>', '<node id="E" x="60" y="0"/>']
    edges += ['<edge id="n_out" from="J" to="N"/>', '<edge id="e_out" from="J" to="E"/>']
    (folder / "x.nod.xml").write_text("<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n")
    (folder / "x.edg.xml").write_text("<edges>\n" + "\n".join(edges) + "\n</edges>\n")
    netconvert = sumolib.checkBinary("netconvert")
    cmd = [netconvert, "-n", "x.nod.xml", "-e", "x.edg.xml", "-o", "multi.net.xml"]
    subprocess.run(cmd + ["--no-turnarounds"], cwd=folder, check=True, capture_output=True)
    ego = [f"s{k}" for k in range(len(ego_m))] + ["n_out"]
    traffic = [f"w{k}" for k in range(len(traffic_m))] + ["e_out"]
    (folder / "multi.toml").write_text(
        'name = "multi"\n[network]\nfile = "multi.net.xml"\n'
        f"[ego]\nroute = {ego}\n[[traffic]]\nroute = {traffic}\n".replace("'", '"')
    )
    return folder / "multi.toml"
