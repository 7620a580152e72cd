import copy
import tomllib

import pytest

from swarm.scenario import builtin_text


@pytest.fixture
def paper_doc():
    """The paper-switching scenario as a fresh TOML document (dict) to mutate."""
    return copy.deepcopy(tomllib.loads(builtin_text("paper-switching")))


def seven_robot_doc(duration=2.0):
    """7 robots, two informed with different a_j, per-edge weights, three graphs on a repeating schedule."""
    robots = []
    offsets = [(2.0, 0.0), (1.2, 1.6), (-0.4, 2.0), (-1.8, 0.9), (-1.8, -0.9), (-0.4, -2.0), (1.2, -1.6)]
    starts = [(5.0, -8.0, 0.9), (-2.0, -6.0, -0.4), (-6.0, -12.0, 1.4), (0.0, -17.0, -1.0), (6.0, -14.0, 2.2),
              (9.0, -9.0, 0.2), (-4.0, -3.0, -1.6)]
    for k in range(7):
        r = {"id": 10 + k, "offset": list(offsets[k]), "initial": list(starts[k])}
        if k == 0:
            r["informed"] = 2.0
        if k == 4:
            r["informed"] = 1.5
        robots.append(r)
    ids = [r["id"] for r in robots]
    ring = [[ids[k], ids[(k + 1) % 7]] for k in range(7)]
    star = [[ids[3], i, 1.5] for i in ids if i != ids[3]]
    chain = [[ids[k], ids[k + 1], 1.0 + 0.25 * k] for k in range(6)]
    return {
        "name": "seven-three-graphs",
        "duration": duration,
        "dt": 0.001,
        "record_interval": 0.01,
        "gains": {"k1": 2.5, "rho1": 2.0, "rho2": 3.0},
        "reference": {"v0": {"mean": 4.0, "terms": [[0.5, 0.7, 0.0]]}, "omega0": 0.4, "initial": [0.0, -10.0, 0.3]},
        "robots": robots,
        "topology": {
            "weight": 2.0,
            "schedule": [[0.0, "ring"], [0.3, "star"], [0.55, "chain"]],
            "period": 0.8,
            "graphs": {"ring": ring, "star": star, "chain": chain},
        },
    }


@pytest.fixture
def seven_doc():
    return seven_robot_doc()
