"""Every default of the process layer in one place: how long each wait may last, how much is kept for whom.

Each wait of a swarm process is bounded by one of these (or by a command-line option that defaults to one), so
a process never hangs: it either gets what it waits for or ends with one `error:` line saying what did not come.
"""

from __future__ import annotations

# ---- joining and leaving a run (every process, through agents.process) --------------------------------------
JOIN_TIMEOUT_S = 60.0  # find the topology manager (and so the scenario) and the launcher
# open the session with the router: on a link losing 10 % of its packets this took p99 4.2 s, max 11 s (200
# tries; TCP resends a lost SYN after 1, 3, 7 s), and 2 of 100 tries failed at 5 s. Commands a person waits for
# at a terminal (`swarm topology set`) keep swarm.transport's 5 s
CONNECT_TIMEOUT_S = 20.0
START_TIMEOUT_S = 300.0  # joined, wait for the launcher's start signal
DONE_TIMEOUT_S = 60.0  # finished its own steps, wait for the launcher's done signal (the others may still run)
LAUNCHER_GRACE_S = 3.0  # the launcher's token may vanish this long (a router restart) before the others stop
QUERY_TIMEOUT_S = 1.0  # one zenoh get; a lost answer is asked again until the caller's own deadline
SET_TIMEOUT_S = 5.0  # `swarm topology set` waits this long for the manager's answer

# ---- each step (robots) ----------------------------------------------------------------------------------------
STEP_TIMEOUT_S = 10.0  # --step-timeout: the launcher ends the run when a robot or its router is missing this long
GIVE_UP_FACTOR = 2.0  # a process waiting for another gives up by itself only after this many step timeouts: the
# launcher, which can name what is missing (the robots, their hosts), decides first
RECEIVE_WINDOW = 0.9  # --receive-window, realtime, of a step: 0.5 left 15-45 % of neighbour data held, 0.9 ~5 %
PULL_AFTER_S = 0.25  # lockstep: a message missing this long is fetched again from its sender's queryable
REPULL_EVERY_S = 1.0  # ... and again this often while it is still missing
KEEP_SAMPLES = 512  # samples a robot keeps, so that the launcher can fetch any it missed (a router outage)

# ---- supervision (the launcher) --------------------------------------------------------------------------------
SUPERVISE_POLL_S = 0.05  # how often the launcher looks at its children
TERMINATE_GRACE_S = 1.5  # SIGTERM, then SIGKILL after this
KILL_WAIT_S = 5.0  # a SIGKILLed child is gone within this (the kernel reaps it)
EXIT_WAIT_S = 5.0  # after the done signal, each child gets this long to exit by itself (then it is stopped)
VIEWER_EXIT_WAIT_S = 15.0  # ... the viewer longer: it finishes writing its recording
HANG_GRACE_S = 0.5  # a child whose token has been gone this long while its process lives is hung (after its lease)
LINK_GRACE_S = 3.0  # after the launcher's own router link comes back, tokens get this long to reappear
MAX_RESTARTS = 3  # --max-restarts, per process
CHECKPOINT_MAX_STEPS = 100  # robots checkpoint at every record step and at least this often
VIEWER_JOIN_S = 10.0  # the launcher waits this long for the viewer before the start, never after
SAMPLES_GRACE_S = 5.0  # once every robot has reported, the last samples get this long to arrive


def keep_sent_steps(robots: int, checkpoint_every: int) -> int:
    """How many of its own step messages a robot keeps for neighbours that missed one or restart. A restarted
    robot replays from the newest step at which every robot has a checkpoint; in lockstep neighbours are at most
    one step apart, so no live robot is more than (robots + checkpoint_every) steps past that point, twice that
    while a restarted robot replays."""
    return max(256, 2 * (robots + checkpoint_every) + 64)
