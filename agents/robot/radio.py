"""A robot's edges of a range-limited graph ([communication], swarm.communication): decided each step from what it
senses on the pose cells (agents.robot.sensing), not handed out by the topology manager. A plain value holder,
no zenoh: the proximity store hands it the step's poses.

At step k a robot is linked with every robot of the team whose step-k pose is within range - hysteresis of its
own, and stays linked while within range (`swarm.communication.linked`, on the same d2 the other end computes);
its neighbours' values for the law come from the same state messages (the pose cells carry the exchanged rows),
summed in scenario order as the simulator's CSR rows are. The hysteresis state is the set linked at the step
before: carried in the robot's checkpoints (Sample `links`) and handed back to its successor (Resume `links`).
With maintain, the look-ahead points of the linked robots that are also its neighbours in the formation go to the
safety filter, whose barrier keeps them within `keep`.
"""

from __future__ import annotations

import math

from swarm.communication import Communication, formation_linked, linked


class Radio:
    """Robot `me`'s links at the step just decided, and its counts of edges added and removed."""

    def __init__(self, comm: Communication, *, me: int, order: dict[int, int], offsets):
        self.comm, self.me = comm, me
        self.ox = [float(v) for v in offsets[0]]
        self.oy = [float(v) for v in offsets[1]]
        self.mine = order[me]
        self.linked: frozenset[int] = frozenset()  # the robots it is linked with (after the step decided)
        self.values: list[tuple[float, ...]] = []  # the exchanged rows of those it uses, in scenario order
        self.steps: list[int] = []  # the step each of those was sent at
        self.added = self.removed = 0
        self.one_sided = 0  # realtime: robot-steps an edge it decided was not (yet) listed by the other end

    def restore(self, links: list[int] | None, counts: list[int] | None) -> None:
        """A restarted robot's hysteresis state and counts, from its checkpoint."""
        self.linked = frozenset(links or ())
        if counts is not None:
            self.added, self.removed = counts

    def decide(self, found, lookahead: float, listed: dict | None = None) -> list[tuple[float, float]] | None:
        """The step's links from `found` [(scenario order, id, d2, pose entry, fresh, its step)], sorted by order;
        `values` and `steps` then hold the exchanged rows of those it uses and the steps they were sent at. Returns
        the look-ahead points of the kept ones (maintain), else None. A robot out of the team (a pose without
        exchanged rows: stopped) is not linked. `listed` (realtime): robot id -> the links its newest message
        lists (its hysteresis state at that step); an edge is used only if the other end decides it too, which
        this end works out from the same d2 and that state: with both poses of the step, exactly the other's
        decision (lockstep's graph, with no step's lag); with one stale, near a threshold the two may decide apart,
        and then neither uses it, nor keeps it as its hysteresis state (an edge one end held and the other not
        would stay one-sided while in the band). A robot whose pose is not `fresh` (realtime: not heard for a while) keeps the
        edge its newest pose decides, and its barrier, but its values are not summed."""
        comm, was = self.comm, self.linked
        now = [(o, rid, pose, fresh, step, d2) for o, rid, d2, pose, fresh, step in found
               if len(pose) > 3 and linked(d2, rid in was, comm)]
        if listed is not None:  # and its hysteresis state is what both ends use: they agree again by the next step
            used = [x for x in now if linked(x[5], self.me in listed.get(x[1], ()), comm)]
            self.one_sided += len(now) - len(used)
            now = used
        ids = frozenset(x[1] for x in now)
        self.added += len(ids - was)
        self.removed += len(was - ids)
        self.linked = ids
        self.values = [x[2][3:7] for x in now if x[3]]
        self.steps = [x[4] for x in now if x[3]]
        if not comm.maintain:
            return None
        ox, oy = self.ox[self.mine], self.oy[self.mine]
        return [(p[0] + lookahead * math.cos(p[2]), p[1] + lookahead * math.sin(p[2])) for o, _, p, *_ in now
                if formation_linked(ox - self.ox[o], oy - self.oy[o], comm)]

    def figures(self) -> dict:
        """What its report says of its links (swarm.wire.messages.Report.links)."""
        return {"added": self.added, "removed": self.removed, "one_sided": self.one_sided}

    def held(self) -> list[int]:
        """What a checkpoint carries: the robots linked at the step before it."""
        return sorted(self.linked)

