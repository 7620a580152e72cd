"""The robots' checkpoints as the launcher receives them, and where a restarted robot resumes from: a consistent
snapshot in lockstep (as in Flink), each robot's newest in realtime. Pure: no process, no network."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Held:
    """What a robot's checkpoint holds for its restart: its state (swarm.law rows), and what else its successor
    takes back there: its end of the modelled network (`[network]`, swarm.network_one's snapshot) and its safety
    filter's counters so far (`[safety]`: steps it acted, steps it was infeasible)."""

    state: list[float]
    network: list[float] | None = None
    counters: list[int] | None = None
    links: list[int] | None = None  # [communication]: the robots it was linked with at the step before
    link_counts: list[int] | None = None  # ... and its edges added and removed so far


class LockstepCheckpoints:
    """The robots' checkpoints as the launcher receives them, and the step a restarted robot resumes from.

    A restarted robot resumes from `complete`, the newest step at which every robot has a checkpoint (a
    consistent snapshot, as in Flink), and re-reads the messages it needs to redo the steps after it from its
    neighbours, which keep their last messages. Resuming there is what keeps a run with restarts exactly equal to
    one without: two neighbours restarted around the same time resume from the same step, so each can re-read
    the other's messages from there. To keep it so, a restart forgets the robot's checkpoints after that step
    (its new incarnation earns them again) and ignores what an older incarnation still had in flight. Only steps
    from `complete` on are kept: a handful in a healthy run."""

    def __init__(self, initial: dict[int, list[float]]):
        self.ids = tuple(initial)
        self.by_step: dict[int, dict[int, list[float]]] = {0: dict(initial)}
        self.latest = {rid: 0 for rid in self.ids}
        self.incarnation = {rid: 0 for rid in self.ids}
        self.complete = 0

    def add(self, robot_id: int, step: int, state: list[float], incarnation: int) -> None:
        if self.incarnation.get(robot_id, -1) > incarnation or step < self.complete:
            return
        at = self.by_step.setdefault(step, {})
        at[robot_id] = state
        self.latest[robot_id] = max(self.latest[robot_id], step)
        if step > self.complete and len(at) == len(self.ids):
            self.complete = step
            for s in [s for s in self.by_step if s < step]:
                del self.by_step[s]

    def resume(self, robot_id: int) -> tuple[int, list[float], int]:
        """(step, state, incarnation) for a restart of `robot_id`."""
        self.incarnation[robot_id] += 1
        step = self.complete
        for s, states in self.by_step.items():
            if s > step:
                states.pop(robot_id, None)
        self.latest[robot_id] = step
        return step, self.by_step[step][robot_id], self.incarnation[robot_id]

    def newest(self, robot_id: int) -> tuple[int, list[float]]:
        step = self.latest[robot_id]
        return step, self.by_step[step][robot_id]

    @property
    def floor(self) -> int:
        """No robot needs anything from before this step to resume (the reference restarts from here)."""
        return self.complete

    @property
    def floor_of_team(self) -> int:
        """The newest step every robot has checkpointed (`--journal-sync checkpoint` syncs as it moves)."""
        return self.complete

    @property
    def held(self) -> int:
        return sum(len(v) for v in self.by_step.values())


class RealtimeCheckpoints:
    """Realtime needs no consistent snapshot: a restarted robot rejoins at the current wall-clock step from its
    own newest checkpoint (or from the newer message its neighbours hold, see agents.robot.agent). One per robot."""

    def __init__(self, initial: dict[int, list[float]]):
        self._newest = {rid: (0, state) for rid, state in initial.items()}
        self.incarnation = {rid: 0 for rid in initial}

    def add(self, robot_id: int, step: int, state: list[float], incarnation: int) -> None:
        if self.incarnation.get(robot_id, -1) > incarnation:
            return
        if step >= self._newest[robot_id][0]:
            self._newest[robot_id] = (step, state)

    def resume(self, robot_id: int) -> tuple[int, list[float], int]:
        self.incarnation[robot_id] += 1
        step, state = self._newest[robot_id]
        return step, state, self.incarnation[robot_id]

    def newest(self, robot_id: int) -> tuple[int, list[float]]:
        return self._newest[robot_id]

    @property
    def floor(self) -> int:
        return 0  # the realtime reference restarts from the wall clock

    @property
    def floor_of_team(self) -> int:
        """The oldest of the robots' newest checkpoints."""
        return min(step for step, _ in self._newest.values())

    @property
    def held(self) -> int:
        return len(self._newest)
