"""A spec naming an existing network -> a scenario folder: the network copied in, the routes
(ego and traffic, in the order the ego meets them), the .sumocfg and the spec record. Atomic:
a failure anywhere leaves the previous folder as it was."""

import json
import shutil
from pathlib import Path

from rlmpc_sumo.scenario.conflicts import measure_own_geometry, read_own_geometry
from rlmpc_sumo.scenario.geometry import ScenarioGeometry
from rlmpc_sumo.scenario.names import scenario_files, staged_folder
from rlmpc_sumo.scenario.network import routes_xml, sumocfg_xml
from rlmpc_sumo.scenario.spec import NetworkScenarioSpec, spec_record


def prepare_own_network(spec: NetworkScenarioSpec, folder: Path) -> ScenarioGeometry:
    """Write the scenario folder for `spec` and return its measured geometry."""
    with staged_folder(folder) as tmp:
        files = scenario_files(spec.name, tmp)
        shutil.copyfile(spec.network_path, files["net.xml"])
        files["sumocfg"].write_text(sumocfg_xml(spec.name))
        geometry = measure_own_geometry(spec, files["net.xml"], files["sumocfg"])
        routes = [c.route_edges for c in geometry.crossings]
        files["rou.xml"].write_text(routes_xml(list(spec.ego.route), routes, box_shape=True))
        files["spec.json"].write_text(json.dumps(spec_record(spec), indent=2) + "\n")
    return read_own_geometry(spec, folder)
