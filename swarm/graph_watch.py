"""The emergent graph of a distributed `[communication]` run, watched from the robots' samples (numpy and the
standard library only, no I/O): what the topology manager reports in that mode instead of handing out a schedule.

Every record step's samples carry each robot's pose and the links it was in at the step before (the hysteresis
state); once all of a step's samples are in, the step's edges follow by the robots' own rule
(swarm.communication.edges_at), and with them lambda2 and the graph's parts (its connected components). The same
numbers as the simulator's GraphLog at that step, bit for bit, in lockstep. The graph between record steps is not
seen: an edge that came and went between two of them is counted by the robots (metrics' edges_added), not here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.communication import edges_at, lambda2
from swarm.graph import components


@dataclass(frozen=True)
class Observation:
    """The graph of record step `step`: its edges as robot-id pairs (scenario order), lambda2 (None past
    LAMBDA2_MAX_ROBOTS) and its parts (robot ids, each in scenario order; one part: connected)."""

    step: int
    edges: list[tuple[int, int]]
    lambda2: float | None
    parts: list[list[int]]

    @property
    def split(self) -> bool:
        return len(self.parts) > 1


@dataclass
class WatchedEpoch:
    """Record steps from `start` (to the next epoch's start, or past the newest observed step) with these edges."""

    start: int
    end: int
    edges: list[tuple[int, int]]


class GraphWatch:
    """Gathers record steps' samples; `add` returns the observations of the steps it completes. A step whose
    samples come after a later step was complete is too late (reordered in flight) and is not observed."""

    def __init__(self, scn):
        assert scn.communication is not None
        self.comm, self.steps, self.record_every = scn.communication, scn.steps, scn.record_every
        self.ids, self.index_of, self.m = list(scn.robot_ids), scn.index_of, len(scn.robots)
        self.pending: dict[int, dict[int, tuple[float, float, list[int]]]] = {}
        self.observed_until = -1
        self.epochs: list[WatchedEpoch] = []

    def add(self, robot_id: int, step: int, pose, links: list[int] | None) -> Observation | None:
        """One robot's sample of `step`; the step's observation when this sample completed it."""
        complete = self.gather(robot_id, step, pose, links)
        if complete is None:
            return None
        seen = self.observe(*complete)
        self.record(seen)
        return seen

    def gather(self, robot_id: int, step: int, pose, links: list[int] | None) -> tuple[int, dict] | None:
        """`add`'s first part, cheap: (step, every robot's (x, y, links)) when this sample completed the step."""
        if step <= self.observed_until or (step % self.record_every and step != self.steps):
            return None
        by_robot = self.pending.setdefault(step, {})
        by_robot[robot_id] = (pose[0], pose[1], list(links or []))
        if len(by_robot) < self.m:
            return None
        del self.pending[step]
        for k in [k for k in self.pending if k < step]:
            del self.pending[k]
        self.observed_until = step
        return step, by_robot

    def record(self, seen: Observation) -> None:
        """`add`'s last part: the observation joins the epochs (in the order the steps completed)."""
        if self.epochs and self.epochs[-1].edges == seen.edges:
            self.epochs[-1].end = seen.step + 1
            return
        if self.epochs:
            self.epochs[-1].end = seen.step
        self.epochs.append(WatchedEpoch(seen.step, seen.step + 1, seen.edges))

    def observe(self, step: int, by_robot: dict) -> Observation:
        """The graph of `step` from every robot's (x, y, links): its edges, parts and lambda2 (a dense eigenvalue
        solve: the costly part at hundreds of robots). Reads nothing that `gather` changes."""
        x, y = np.zeros(self.m), np.zeros(self.m)
        for rid, (px, py, _) in by_robot.items():
            x[self.index_of[rid]], y[self.index_of[rid]] = px, py
        links = {rid: v[2] for rid, v in by_robot.items()}
        i, j = edges_at(self.comm, self.m, x, y, links, self.index_of, decide=step < self.steps)
        parts = components(self.m, i, j)
        lam = lambda2(self.m, i, j, self.comm.weight) if len(parts) == 1 else 0.0
        ids = self.ids
        return Observation(step, [(ids[a], ids[b]) for a, b in zip(i.tolist(), j.tolist())], lam,
                           [[ids[a] for a in part] for part in parts])

    def epochs_from(self, step: int) -> list[WatchedEpoch]:
        """The observed epochs that end after `step`."""
        return [e for e in self.epochs if e.end > step]


def change_line(before: Observation | None, now: Observation, t: float, *, every: bool = False,
                most: int = 8) -> str | None:
    """`swarm topology watch`'s line for `now` (at `t` s): the edges that came and went since `before`, lambda2,
    and the parts when split; None when nothing changed (unless `every`)."""
    old = set(before.edges) if before is not None else set()
    new = set(now.edges)
    came, went = sorted(new - old), sorted(old - new)
    if before is not None and not came and not went and not every:
        return None

    def pairs(sign: str, edges: list) -> str:
        shown = " ".join(f"{sign}{a}-{b}" for a, b in edges[:most])
        return shown + (f" (+{len(edges) - most} more)" if len(edges) > most else "")

    changes = " ".join(p for p in (pairs("+", came), pairs("-", went)) if p)
    lam = "lambda2 -" if now.lambda2 is None else f"lambda2 {now.lambda2:.3f}"
    state = ("SPLIT into " + " | ".join("{" + ",".join(map(str, part)) + "}" for part in now.parts) if now.split
             else "connected")
    return f"t = {t:8.2f} s  step {now.step:6d}  {len(now.edges):3d} edges  {lam}  {state}" + (
        f"  {changes}" if changes else "")
