"""The zenoh side of a robot's sensing (agents.robot.sensing holds what it senses): its state put again on the
key of its grid cell, `swarm/<ns>/pose/<cx>/<cy>/<id>`, and subscribers to the 3 x 3 cells around its own,
followed as it moves. Cells are `track_range` wide, so those nine cover everything it tracks; a robot hears the
robots near it, and the traffic grows with the robots per neighbourhood, not with m^2.

Present only when the scenario has `[safety]` or `[communication]` (whose robots take their neighbours' values
from these messages too, agents.robot.radio): without them no key, no subscriber, no code path.
"""

from __future__ import annotations

import math

import zenoh

from agents.robot.inbox import Inbox
from agents.robot.radio import Radio
from agents.robot.sensing import Proximity
from agents.runtime.receipt import Drops
from agents.runtime.waits import replies
from swarm.law import X, Y
from swarm.safety import Sensed
from swarm.scenarios import Scenario
from swarm.wire.keys import Keys, range_selector


class Sensing:
    """Robot `robot_id`'s sensing: publish, follow its cells, and give the filter what it senses at a step."""

    def __init__(self, session: zenoh.Session, keys: Keys, scn: Scenario, robot_id: int, inbox: Inbox):
        self.session, self.keys, self.robot_id = session, keys, robot_id
        self.drops = Drops()  # what it dropped of the poses (its figures' `dropped`; the robot's total counts it too)
        self.proximity = Proximity(
            inbox, me=robot_id, safety=scn.safety, v_max=scn.limits.v_max, dt=scn.dt, order=scn.index_of,
            initial={r.id: r.initial for r in scn.robots}, drops=self.drops, comm=scn.communication,
            lookahead=0.0 if scn.filter is None else scn.filter.lookahead)
        comm = scn.communication
        self.radio = None if comm is None else Radio(comm, me=robot_id, order=scn.index_of, offsets=scn.offsets)
        self.cell_size = self.proximity.reach
        self.cell: tuple[int, int] | None = None
        self.subs: dict[tuple[int, int], zenoh.Subscriber] = {}
        self.pubs: dict[tuple[int, int], zenoh.Publisher] = {}

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell_size), math.floor(y / self.cell_size)

    def follow(self, state: list[float]) -> None:
        """Listen to the cells around the robot's centre (only when it has moved to another cell)."""
        cell = self.cell_of(state[X], state[Y])
        if cell == self.cell:
            return
        self.cell = cell
        wanted = {(cell[0] + a, cell[1] + b) for a in (-1, 0, 1) for b in (-1, 0, 1)}
        for c in list(self.subs.keys() - wanted):
            self.subs.pop(c).undeclare()
        offer = self.proximity.offer
        for c in sorted(wanted - self.subs.keys()):
            self.subs[c] = self.session.declare_subscriber(self.keys.pose_cell(*c),
                                                           lambda s: offer(s.payload.to_bytes()))

    def publish(self, state: list[float], payload: bytes) -> None:
        """The step's state message on the key of the robot's cell."""
        cell = self.cell_of(state[X], state[Y])
        pub = self.pubs.get(cell)
        if pub is None:
            if len(self.pubs) > 16:  # a robot that travels far keeps few publishers
                self.pubs.pop(next(iter(self.pubs))).undeclare()
            pub = self.pubs[cell] = self.session.declare_publisher(
                self.keys.pose_cell(*cell, self.robot_id), congestion_control=zenoh.CongestionControl.BLOCK)
        pub.put(payload)

    def resumed(self, step: int, state: list[float]) -> None:
        """A restarted robot does not know who was near at `step`: it tracks every robot there (its first step waits
        for, and fetches, every robot's step message; those out of reach are let go at once), asks every robot's
        state of that step once to begin with (a session just opened may not reach every queryable yet: what
        does not come is fetched again), and listens to its cells."""
        p = self.proximity
        with p.inbox:
            p.tracked = set(p.order) - {p.me}
            p.own[step] = (state[X], state[Y])
            p.done = step - 1
        for payload in replies(self.session, range_selector(self.keys.all_states, step, step + 1), self.drops):
            p.offer(payload)
        self.follow(state)

    def _pull(self, robot_id: int, step: int) -> None:
        for payload in replies(self.session, range_selector(self.keys.robot_state(robot_id), step, step + 1),
                               self.drops):
            self.proximity.offer(payload)

    def sensed(self, k: int, state: list[float], *, lockstep: bool, check, give_up_s: float,
               window_s: float | None = None) -> Sensed:
        """What the filter gets at step k (lockstep: after every tracked robot's step-k pose is in; realtime: once
        they are, or `window_s` from now)."""
        if lockstep:
            self.proximity.wait(k, self._pull, check, give_up_s)
        elif window_s is not None:
            self.proximity.wait_window(k, window_s, give_up_s)
        return self.proximity.sense(k, state[X], state[Y], realtime=not lockstep, radio=self.radio)

    def figures(self, acting: int, infeasible: int) -> dict:
        """What the robot reports of its safety filter (swarm.wire.messages.Report.safety)."""
        p = self.proximity
        d, step, rid = p.least
        return {"min_distance": None if math.isinf(d) else d, "min_step": step, "min_with": rid,
                "acting": acting, "infeasible": infeasible, "misses": p.misses, "stale": p.stale,
                "max_age_steps": p.max_age_steps, "dropped": self.drops.count}
