"""What a robot senses of the robots near it, for the safety filter (swarm.safety): their poses, from the state
messages they also put on the key of their grid cell. A plain store with no zenoh session; the agent feeds it
(`offer`) and follows its cells (`cells`).

What a robot senses at step k (docs/safety.md): in lockstep, the step-k poses of every robot of the team whose
centre is within `sensing_range` of its own at step k, exactly as `swarm simulate` does. To know whom to wait for,
it tracks every robot it has heard within `track_range` (sensing_range plus what two robots at v_max close in
TRACK_LEAD_S), starting from the scenario's initial poses: a robot can reach sensing range only by crossing that
band, while its messages reach the cells this robot listens to. A robot first heard already within sensing range
of a step this robot has done is a `miss` (counted and reported: the run is then no longer that of simulate).
In realtime, the newest pose of each robot heard, if no older than SENSE_MAX_AGE_S; older ones (within reach)
are counted, and with [communication] still decide that robot's edge (agents.robot.radio).

A robot out of the team (lost, left, or not come yet) stays where it stopped, an obstacle, as in simulate: its
process (or, once it is gone, the launcher standing in for it) puts its frozen pose on the cells with the steps it
is out for (RobotState `out`: from its first step out to the end of the plan it holds), so that a robot needs no
message of it for each of those steps, in lockstep or realtime.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from agents.defaults import PULL_AFTER_S, SENSE_MAX_AGE_S, TRACK_LEAD_S
from agents.robot.inbox import Inbox
from agents.runtime.errors import RunAborted
from agents.runtime.receipt import Drops, decoded
from swarm.communication import Communication
from swarm.safety import Safety, Sensed
from swarm.wire import messages as msg

KEEP_POSE_STEPS = 64  # poses kept per robot behind the step being done


def heard_range(safety: Safety | None, comm: Communication | None) -> float:
    """How far a robot takes others into account: [safety]'s sensing range, [communication]'s range."""
    return max(0.0 if safety is None else safety.sensing_range, 0.0 if comm is None else comm.range)


def track_range(safety: Safety | None, v_max: float, comm: Communication | None = None) -> float:
    """How far out a robot is tracked: the range it hears others within plus what two robots at top speed close in
    TRACK_LEAD_S (infinite without a top speed: every robot)."""
    return heard_range(safety, comm) + 2.0 * v_max * TRACK_LEAD_S


def tracks(scn) -> bool:
    """Whether a scenario's robots sense each other on the pose cells: with [safety] or [communication]."""
    return scn.safety is not None or scn.communication is not None


class Proximity:
    """The poses of the robots near robot `me` by step, who is tracked, and what was sensed. `order` maps a robot
    id to its column in the scenario (sensed robots go to the filter in that order); `initial` the poses at step 0
    of every robot."""

    def __init__(self, inbox: Inbox, *, me: int, safety: Safety | None, v_max: float, dt: float,
                 order: dict[int, int], initial: dict[int, tuple], drops: Drops,
                 comm: Communication | None = None, lookahead: float | None = None):
        self.drops = drops
        self.inbox, self.me, self.safety, self.dt = inbox, me, safety, dt
        self.order = order
        self.reach = track_range(safety, v_max, comm)
        self.heard = heard_range(safety, comm)  # a robot first heard within this of a step done is a miss
        self.lookahead = safety.lookahead if lookahead is None else lookahead  # of the filter's points
        self.poses: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.frozen: dict[int, tuple[int, int, tuple[float, float, float]]] = {}  # out of the team: from, until, pose
        self.listed: dict[int, tuple[int, frozenset]] = {}  # [communication]: each robot's newest (step, links)
        self.own: dict[int, tuple[float, float]] = {}
        x0, y0 = initial[me][:2]
        self.tracked = {rid for rid, p in initial.items()
                        if rid != me and math.hypot(p[0] - x0, p[1] - y0) <= self.reach}
        self.done = -1  # the last step this robot has filtered
        self.misses = 0
        self.stale = 0  # realtime: poses dropped for their age
        self.max_age_steps = 0
        self.least = (math.inf, -1, -1)  # (centre distance [m], step, robot id)

    # ---- what arrives ---------------------------------------------------------------------------------------
    def offer(self, payload: bytes) -> None:
        m = decoded(msg.RobotState.decode, payload, self.drops)
        if m is None:
            return
        if m.robot_id not in self.order:
            self.drops()  # not a robot of this run
            return
        with self.inbox:
            if m.robot_id == self.me or m.step <= self.done - KEEP_POSE_STEPS and m.out is None:
                return
            if m.out is not None:
                self.frozen[m.robot_id] = _merged(self.frozen.get(m.robot_id), m.out, tuple(m.pose))
            else:  # the pose, then what a neighbour in range sums ([communication]), then its zhat3 (a seed's)
                self.poses.setdefault(m.robot_id, {})[m.step] = (*m.pose, *m.exchanged, m.zhat3)
                if m.links is not None and m.step >= self.listed.get(m.robot_id, (-1,))[0]:
                    self.listed[m.robot_id] = (m.step, frozenset(m.links))
            if m.robot_id not in self.tracked:
                self._discovered(m.robot_id, m.step, m.pose)
            self.inbox.arrived()

    def _discovered(self, rid: int, step: int, pose) -> None:
        """A robot heard for the first time (or again after it went out of reach): tracked if near."""
        mine = self.own.get(step)
        if mine is None:
            mine = self.own.get(self.done)
        if mine is None or math.hypot(pose[0] - mine[0], pose[1] - mine[1]) > self.reach:
            return
        self.tracked.add(rid)
        if step <= self.done and step in self.own:
            ox, oy = self.own[step]
            if math.hypot(pose[0] - ox, pose[1] - oy) <= self.heard:
                self.misses += 1  # it was within range at a step already done without it

    # ---- lockstep -------------------------------------------------------------------------------------------
    def wait(self, k: int, pull: Callable[[int, int], None], check: Callable[[], float], give_up_s: float) -> None:
        """Until the step-k pose of every tracked robot in the team at step k is in; a missing one is fetched
        again after PULL_AFTER_S; RunAborted after `give_up_s`."""
        started = pulled = time.monotonic()

        def missing() -> list[int]:
            return [r for r in self.tracked if k not in self.poses.get(r, ()) and self._frozen_at(r, k) is None]

        with self.inbox:
            while True:
                lacking = missing()
                if not lacking:
                    return
                now = time.monotonic()
                if now - started > give_up_s:
                    raise RunAborted(f"sensing: no pose of step {k} from robot {lacking[0]} within {give_up_s:g} s")
                if now - pulled > PULL_AFTER_S:
                    self.inbox.cond.release()
                    try:
                        for r in lacking:
                            pull(r, k)
                        started += check()  # the time held (no launcher) does not count
                    finally:
                        self.inbox.cond.acquire()
                    pulled = time.monotonic()
                    continue
                self.inbox.wait(PULL_AFTER_S, until=lambda: not missing())

    def seed_rows(self, k: int, x: float, y: float, linked, *, recent_steps: int, wait_s: float) -> list[tuple]:
        """Realtime, a robot back from a freeze at step k at (x, y): the estimates (swarm.law rows ZETA1..ZHAT3)
        of the robots it is `linked` with that are still within range of it, from their newest messages, in
        scenario order; waiting up to `wait_s` for each to have one within `recent_steps` of k (what came before
        its freeze would pull it back), then taking what there is."""
        deadline = time.monotonic() + wait_s
        reach2 = self.heard * self.heard
        with self.inbox:
            while True:
                got = {rid: self._pose_at(k, rid, self.poses.get(rid, {}), True) for rid in linked}
                if all(pose is not None and age <= recent_steps for pose, age in got.values()):
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.inbox.wait(min(left, PULL_AFTER_S))
        rows = []
        for rid in sorted((r for r, (pose, _) in got.items() if pose is not None), key=self.order.__getitem__):
            pose = got[rid][0]
            if len(pose) > 3 and (x - pose[0]) ** 2 + (y - pose[1]) ** 2 <= reach2:  # not stopped, in range
                rows.append(pose[3:])
        return rows

    def wait_window(self, k: int, window_s: float, give_up_s: float) -> None:
        """Realtime: until the step-k pose of every tracked robot is in (or it is stopped at k, or has sent a later
        step: it will not send step k), for `window_s` at most, then the newest are used; longer only for a tracked
        robot never heard from yet (the run's first steps: as a topology robot waits for its neighbours'),
        RunAborted after `give_up_s`."""
        def complete() -> bool:
            return all(self._settled(r, k) for r in self.tracked)

        def heard() -> bool:
            return all(r in self.poses or r in self.frozen for r in self.tracked)

        started = time.monotonic()
        deadline = started + window_s
        with self.inbox:
            while not complete():
                left = deadline - time.monotonic()
                if left <= 0 and heard():
                    return
                if time.monotonic() - started > give_up_s:
                    lacking = sorted(r for r in self.tracked if r not in self.poses and r not in self.frozen)
                    raise RunAborted(f"sensing: nothing from robot {lacking[0]} within {give_up_s:g} s (step {k})")
                self.inbox.wait(left if left > 0 else PULL_AFTER_S, until=complete if left > 0 else heard)

    def _settled(self, rid: int, k: int) -> bool:
        by_step = self.poses.get(rid, {})
        return k in by_step or self._frozen_at(rid, k) is not None or any(s > k for s in by_step)

    # ---- what the filter gets -------------------------------------------------------------------------------
    def sense(self, k: int, x: float, y: float, *, realtime: bool, radio=None) -> Sensed:
        """The look-ahead points of the robots within sensing range of (x, y) at step k, in scenario order; their
        least centre distance is kept. Lockstep: their step-k poses; realtime: their newest (aged at most
        SENSE_MAX_AGE_S). Trackers out of reach are let go. With a `radio` ([communication]), the step's edges
        are decided from the same poses (agents.robot.radio), and with maintain the points of the kept ones go to
        the filter too; in realtime a robot heard last longer ago than SENSE_MAX_AGE_S keeps its edge decided on
        its newest pose (its absence is no evidence of its distance), but its values are not used."""
        found = self._scan(k, x, y, realtime)
        points = []
        if self.safety is not None:
            ell, r2 = self.lookahead, self.safety.sensing_range * self.safety.sensing_range
            for _, rid, d2, pose, fresh, _ in found:
                if d2 > r2 or not fresh:
                    continue
                d = math.sqrt(d2)
                if d < self.least[0]:
                    self.least = (d, k, rid)
                points.append((pose[0] + ell * math.cos(pose[2]), pose[1] + ell * math.sin(pose[2])))
        listed = {rid: links for rid, (_, links) in self.listed.items()} if realtime else None
        kept = None if radio is None else radio.decide(found, self.lookahead, listed)
        return Sensed.of_one(points, kept)

    def _scan(self, k: int, x: float, y: float, realtime: bool) -> list[tuple[int, int, float, tuple, bool, int]]:
        """(scenario order, robot id, squared centre distance, its pose entry, whether it is fresh, the step it was
        sent at) of every robot heard at step k within tracking reach, sorted by scenario order; d2 from this
        robot's x minus the other's, as the other gets it from its own (negation is exact). Realtime: a pose older
        than SENSE_MAX_AGE_S within reach is counted stale (one beyond reach is not: its cells are not heard)."""
        found = []
        with self.inbox:
            self.own[k] = (x, y)
            self.own.pop(k - KEEP_POSE_STEPS, None)
            self.done = k
            for rid in self.poses.keys() | self.frozen.keys():
                by_step = self.poses.setdefault(rid, {})
                pose, age = self._pose_at(k, rid, by_step, realtime)
                if pose is None:
                    continue
                dx, dy = x - pose[0], y - pose[1]
                d2 = dx * dx + dy * dy
                if d2 > self.reach * self.reach:
                    self.tracked.discard(rid)
                else:
                    fresh = age * self.dt <= SENSE_MAX_AGE_S
                    if fresh:
                        self.max_age_steps = max(self.max_age_steps, age)
                    else:
                        self.stale += 1
                    found.append((self.order[rid], rid, d2, pose, fresh, k - age))
                if len(by_step) > 2 * KEEP_POSE_STEPS:  # now and then, not every step
                    for old in [s for s in by_step if s <= k - KEEP_POSE_STEPS]:
                        del by_step[old]
        found.sort()
        return found

    def _frozen_at(self, rid: int, k: int):
        """The pose robot `rid` is stopped at out of the team at step k, if a message of it says so."""
        f = self.frozen.get(rid)
        if f is None or k < f[0] or (f[1] != -1 and k >= f[1]):
            return None
        return f[2]

    def _pose_at(self, k: int, rid: int, by_step: dict, realtime: bool) -> tuple[tuple | None, int]:
        """Robot `rid`'s pose entry at step k and its age in steps: lockstep, its step-k pose (age 0); realtime,
        its newest (a stopped robot's does not age)."""
        if not realtime:
            pose = by_step.get(k)
            return (pose if pose is not None else self._frozen_at(rid, k)), 0
        newest = max((s for s in by_step if s <= k), default=None)
        frozen = self._frozen_at(rid, k)
        if frozen is not None and (newest is None or newest < self.frozen[rid][0]):
            return frozen, 0  # stopped: its pose does not age
        if newest is None:
            return None, 0
        return by_step[newest], k - newest


def _later(until: int, than: int) -> bool:
    """Whether the end `until` of a stay out of the team is later than `than` (-1: no end known, the latest)."""
    return than != -1 and (until == -1 or until > than)


def _merged(old, out: tuple[int, int], pose):
    """A robot's stay out of the team as the messages so far tell it: one that overlaps or follows the one known
    is the same stay, told further (the robot, then the launcher standing in for it); a later one replaces it."""
    if old is None or (old[1] != -1 and out[0] > old[1]):
        return out[0], out[1], pose
    if out[1] != -1 and out[1] < old[0]:
        return old  # an older stay's message, late
    return min(old[0], out[0]), (out[1] if _later(out[1], old[1]) else old[1]), old[2]
