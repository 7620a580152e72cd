"""The ways a swarm process's run can end early, as exceptions that carry one line for its `error:` line. Pure:
the robot's stores and step syncs raise them without importing zenoh."""

from __future__ import annotations


class RunAborted(RuntimeError):
    """The run ended under this process: the launcher went away, or a deadline passed (message says which)."""


class Refused(Exception):
    """A service of the run answered a query with an error reply: `text` is its one line of why."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text


class NoAnswer(Exception):
    """No valid reply came in time; `dropped` replies were malformed or foreign (`last_problem` the last one's)."""

    def __init__(self, dropped: int = 0, last_problem: str = ""):
        super().__init__(dropped, last_problem)
        self.dropped, self.last_problem = dropped, last_problem

    def note(self) -> str:
        """What was dropped meanwhile, for an error line ('' if nothing)."""
        if not self.dropped:
            return ""
        return f" ({self.dropped} malformed or foreign replies dropped; the last: {self.last_problem})"
