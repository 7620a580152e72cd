"""The failure policy: what the launcher does about a process that failed, decided here from plain facts (its
kind, how often it was restarted, how long a remote robot has been gone) so that a test can ask without a run.

`--on-failure restart` restarts it (at most `--max-restarts` times, then `--when-exhausted` says: end the run, or
take a robot out of the team); `drop` takes a robot out at once (the reference and the topology manager are
restarted); `fail` ends the run with one line naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from agents.defaults import MAX_RESTARTS
from agents.kinds import OnFailure, WhenExhausted


class Action(Enum):
    RESTART = "restart"  # the same role and id again, resuming where the run stands
    LOSE = "lose"  # a robot out of the team for good (agents.launcher.absent)
    FAIL = "fail"  # the run ends, with one line naming the process
    WAIT = "wait"  # a remote robot may still come back by itself


@dataclass(frozen=True)
class FailurePolicy:
    on_failure: OnFailure = OnFailure.RESTART
    max_restarts: int = MAX_RESTARTS
    when_exhausted: WhenExhausted = WhenExhausted.FAIL

    @property
    def drops(self) -> bool:
        """A robot that cannot go on is taken out of the team rather than ending the run."""
        return self.on_failure == OnFailure.DROP or (self.on_failure == OnFailure.RESTART
                                                     and self.when_exhausted == WhenExhausted.DROP)

    def exhausted(self, restarts: int) -> bool:
        return restarts >= self.max_restarts

    def for_child(self, *, is_robot: bool, restarts: int, leaving: bool = False) -> Action:
        """A child of this launcher failed, after `restarts` restarts; `leaving`: a lost robot running once more
        until it is out (it is restarted for that, never lost twice)."""
        exhausted = self.exhausted(restarts)
        if is_robot and not leaving and (self.on_failure == OnFailure.DROP or (exhausted and self.drops)):
            return Action.LOSE
        if self.on_failure == OnFailure.FAIL or exhausted:
            return Action.FAIL
        return Action.RESTART

    def for_remote(self, *, gone_for_s: float, step_timeout_s: float) -> Action:
        """A robot started elsewhere whose token has been gone `gone_for_s` (it cannot be restarted from here)."""
        if self.on_failure != OnFailure.FAIL and gone_for_s <= step_timeout_s:
            return Action.WAIT
        return Action.LOSE if self.drops else Action.FAIL

    def limit_note(self, restarts: int) -> str:
        """What an error line adds when restarts ran out."""
        if self.on_failure == OnFailure.FAIL:
            return ""
        return f" (restarted {restarts} times already: --max-restarts {self.max_restarts})"


def failure_text(cause: str, returncode: int | None) -> str:
    """How a failure reads in a status or error line."""
    if cause == "hung":
        return "hung (its liveliness token went away while the process was still there)"
    if returncode is not None and returncode >= 0:
        return f"exited with code {returncode}"
    return f"was killed by signal {-returncode if returncode is not None else '?'}"
