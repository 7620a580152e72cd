"""The run folder: metrics.json, scenario.toml (the resolved scenario) and trajectory.npz."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from swarm.communication import GraphLog
from swarm.scenarios import Scenario, scenario_to_toml
from swarm.simulator import Trajectory


def write_run_folder(out_dir: Path, scn: Scenario, traj: Trajectory, metrics: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    (out_dir / "scenario.toml").write_text(scenario_to_toml(scn), encoding="utf-8")
    np.savez(
        out_dir / "trajectory.npz",
        t=traj.t,
        x=traj.x,
        y=traj.y,
        theta=traj.theta,
        ref=traj.ref,
        robot_ids=np.array(scn.robot_ids, dtype=np.int64),
        active=traj.active if traj.active is not None else np.ones(traj.x.shape, dtype=bool),
        **({} if traj.rho is None else {"rho1": traj.rho[0], "rho2": traj.rho[1]}),
        **({} if traj.graph is None else graph_arrays(traj.graph)),
    )


def graph_arrays(g: GraphLog) -> dict:
    """[communication]: the graph at each sample (edge count, lambda2 or NaN, connected) and the run's counts."""
    return {"graph_edges": np.array(g.edges, dtype=np.int64),
            "graph_lambda2": np.array([np.nan if v is None else v for v in g.lambda2]),
            "graph_connected": np.array(g.connected, dtype=bool),
            "graph_changes": np.array([g.added, g.removed], dtype=np.int64)}


def _graph_of(f, t) -> GraphLog | None:
    if "graph_edges" not in f:
        return None
    lam = f["graph_lambda2"]
    added, removed = (int(v) for v in f["graph_changes"])
    return GraphLog(t=t.tolist(), edges=f["graph_edges"].tolist(), connected=f["graph_connected"].tolist(),
                    lambda2=[None if np.isnan(v) else float(v) for v in lam], added=added, removed=removed,
                    pairs=None)  # (the run folder keeps the counts, not every sample's edges)


def load_trajectory(path: Path) -> Trajectory:
    with np.load(path) as f:
        return Trajectory(t=f["t"], x=f["x"], y=f["y"], theta=f["theta"], ref=f["ref"],
                          active=f["active"] if "active" in f else None,
                          rho=np.stack([f["rho1"], f["rho2"]]) if "rho1" in f else None,
                          graph=_graph_of(f, f["t"]))
