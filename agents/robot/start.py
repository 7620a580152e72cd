"""Where a robot process starts, and what it uses at a step, as values (pure: a test builds them by hand).

`StartPoint`: from the launcher's answer (`Resume`), computed once: step 0 from the initial state, or the
checkpoint a restarted robot resumes from and how far it re-runs steps with inputs fetched at once; changed only
by the two events that move it (`joined`: a robot back in the team, `rejoined`: a realtime restart that took a
newer state back from its neighbours), each returning a new value.

`Part`: the robot's part of the graph at a step (its epoch, its neighbours and their weights, the pattern offset
in use, shifted with the team), made from the epoch and the robot's scenario offset.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from swarm.planner import Epoch
from swarm.wire.messages import Resume


@dataclass(frozen=True)
class StartPoint:
    resumed: bool  # a restart (or a process started once the run was under way)
    incarnation: int  # its restarts, this one included
    absent: bool  # out of the team for good: it asks to join again first
    checkpoint: int  # the launcher's checkpoint it resumes from (0 on a fresh start)
    step: int  # the first step it runs
    state: tuple[float, ...]  # its complete state there (swarm.law rows)
    catch_up_until: int  # lockstep: up to here it re-runs steps the swarm has done, fetching inputs at once

    @classmethod
    def of(cls, resume: Resume, initial: list[float], *, ahead_steps: int) -> StartPoint:
        """`ahead_steps`: how far past the furthest reported step its neighbours may have published since (less
        than a checkpoint interval and one step per robot of the graph)."""
        if not resume.started:
            return cls(False, resume.incarnation, resume.absent, 0, 0, tuple(initial), 0)
        state = tuple(resume.state) if resume.state is not None else tuple(initial)
        return cls(True, resume.incarnation, resume.absent, resume.step, resume.step, state,
                   resume.swarm_step + ahead_steps)

    def joined(self, step: int) -> StartPoint:
        """Let back into the team from `step`: it starts there, with nothing to catch up on."""
        return replace(self, checkpoint=step, step=step, catch_up_until=0)

    def rejoined(self, step: int, state: list[float]) -> StartPoint:
        """Realtime restart: its neighbours held a newer state of it than the launcher's checkpoint."""
        return replace(self, step=step, state=tuple(state))


@dataclass(frozen=True)
class Part:
    epoch: Epoch
    ids: list[int]  # its neighbours, in the plan's order (the law's neighbour-sum order)
    weights: list[float]
    px: float  # the pattern offset in use (the scenario's, minus the team's shift)
    py: float

    @classmethod
    def of(cls, epoch: Epoch, offset: tuple[float, float]) -> Part:
        return cls(epoch, [i for i, _ in epoch.neighbours], [w for _, w in epoch.neighbours],
                   offset[0] - epoch.shift[0], offset[1] - epoch.shift[1])

    def covers(self, k: int) -> bool:
        return self.epoch.start <= k < self.epoch.end
