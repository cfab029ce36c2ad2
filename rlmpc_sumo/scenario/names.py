"""Names inside a scenario folder: its files, the ego's and the crossing roads' edges, the
vehicle type. The network writer and the geometry reader both use them."""

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rlmpc_sumo.errors import ScenarioError
from rlmpc_sumo.scenario.spec import ScenarioSpec

VTYPE_ID = "car"


def ego_edges(spec: ScenarioSpec) -> list[str]:
    """Edge ids of the ego route, in driving order."""
    return [f"ego_{i}" for i in range(len(spec.crossings) + 1)]


def crossing_edges(index: int) -> list[str]:
    """Edge ids of crossing road `index`, in driving order."""
    return [f"x{index}_in", f"x{index}_out"]


def scenario_files(name: str, folder: Path) -> dict[str, Path]:
    """Paths of every file a scenario folder holds."""
    return {
        ext: Path(folder) / f"{name}.{ext}"
        for ext in ("nod.xml", "edg.xml", "con.xml", "rou.xml", "net.xml", "sumocfg", "spec.json")
    }


@contextmanager
def staged_folder(folder: Path) -> Iterator[Path]:
    """A scratch folder beside `folder` to write a scenario into; it replaces `folder` only
    if the block completes (all or nothing: a failure leaves the old folder as it was)."""
    folder = Path(folder)
    tmp = folder.parent / f".{folder.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
    except OSError as exc:
        raise ScenarioError(
            f"cannot create {tmp}: {exc.strerror}; choose a writable --out"
        ) from None
    try:
        yield tmp
        if folder.exists():
            shutil.rmtree(folder)
        tmp.rename(folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
