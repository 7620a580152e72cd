"""Every tunable of the process layer in one place, with its unit: how long each wait may last, how often each
look is taken, how much is kept for whom. (What the viewer draws, and how, is the viewer's own.)

Each wait of a swarm process is bounded by one of these (or by a command-line option that defaults to one), so
a process never hangs: it either gets what it waits for or ends with one `error:` line saying what did not come.
"""

from __future__ import annotations

# ---- joining and leaving a run (every process, through agents.runtime.process) --------------------------------------
JOIN_TIMEOUT_S = 60.0  # find the topology manager (and so the scenario) and the launcher
# open the session with the router: on a link losing 10 % of its packets this took p99 4.2 s, max 11 s (200
# tries; TCP resends a lost SYN after 1, 3, 7 s), and 2 of 100 tries failed at 5 s. Commands a person waits for
# at a terminal (`swarm topology set`) keep swarm.wire.transport's 5 s
CONNECT_TIMEOUT_S = 20.0
START_TIMEOUT_S = 300.0  # joined, wait for the launcher's start signal
DONE_TIMEOUT_S = 60.0  # finished its own steps, wait for the launcher's done signal (the others may still run)
# --launcher-grace: with no launcher, the others hold (no new step; realtime: stand still) this long for `swarm run
# --resume` before they end
LAUNCHER_GRACE_S = 60.0
# a process moving to another router of a mesh (or reconnecting to its own) is away this long at most before its
# absence counts: the others hold only after the launcher's token has been gone this long, and the launcher judges
# a child hung only after its token has been gone this long more than HANG_GRACE_S. A router that is killed is
# left within milliseconds (its TCP link closes); one that hangs after the lease (LEASE_MS), then the move
MOVE_GRACE_S = 1.5
ADOPTED_MARGIN_S = 2.0  # a resumed launcher starts a service that went on (and then went) once its token has been
# gone --step-timeout (the time it goes on without a router) and this long more
STANDBY_GRACE_S = 1.0  # swarm standby --grace: beyond MOVE_GRACE_S without a launcher, a standby takes over
STANDBY_RUN_WAIT_S = 10.0  # a standby waits this long for the launcher's token of its namespace
STANDBY_RETRY_S = 10.0  # a standby whose turn it was not stands again if no launcher came within this
QUERY_TIMEOUT_S = 1.0  # one zenoh get; a lost answer is asked again until the caller's own deadline
ASK_AGAIN_S = 0.1  # ... and a query nobody answered (it ends at once) is asked again after this, not in a busy loop
PRESENCE_POLL_S = 0.25  # a wait on liveliness tokens looks again whether the launcher is gone this often
HOLD_POLL_S = 0.1  # while no launcher leads the run, a process looks this often whether one is back
SET_TIMEOUT_S = 5.0  # `swarm topology set` waits this long for the manager's answer
WATCH_WAIT_S = 60.0  # `swarm topology watch` waits this long for a run's topology manager (it may start first)
OBSERVER_DRAIN_S = 5.0  # the topology manager at a run's end: at most this long to publish the steps complete
DROP_ASK_S = 5 * QUERY_TIMEOUT_S  # the launcher asks the topology manager this long to take a robot out
JOIN_BASE_S = 30.0  # the launcher waits JOIN_BASE_S + JOIN_PER_ROBOT_S * robots for every process to join
JOIN_PER_ROBOT_S = 0.5
START_LEAD_S = 0.3  # realtime: step 0 starts this long after the start signal, so that every robot sees it first

# ---- each step (robots) ----------------------------------------------------------------------------------------
STEP_TIMEOUT_S = 10.0  # --step-timeout: the launcher ends the run when a robot or its router is missing this long
GIVE_UP_FACTOR = 2.0  # a process waiting for another gives up by itself only after this many step timeouts: the
# launcher, which can name what is missing (the robots, their hosts), decides first
RECEIVE_WINDOW = 0.9  # --receive-window, realtime, of a step: 0.5 left 15-45 % of neighbour data held, 0.9 ~5 %
PULL_AFTER_S = 0.25  # lockstep: a message missing this long is fetched again from its sender's queryable
REPULL_EVERY_S = 1.0  # ... and again this often while it is still missing
STEP_POLL_S = 0.2  # a step's wait for what it needs (a message, the team's progress) looks at the run this often
REALTIME_POLL_S = 0.05  # realtime: a wait for a neighbour (or the reference) never heard yet looks again this often
# samples a robot keeps, so that the launcher can fetch any it missed (a router outage; a launcher resumed after
# an outage: the MOVE_GRACE_S of steps before the others held, and a realtime robot's samples for the steps it
# stood still, sent at once when it goes on: 512 lost the oldest of those at 100 Hz). ~170 B each
KEEP_SAMPLES = 4096
LOOKAHEAD_STEPS = 200  # a robot subscribes to a coming neighbour this many steps before the switch
PREFETCH_STEPS = 500  # ... and asks the topology manager for more plan this many steps before it runs out
REFERENCE_PULL_STEPS = 500  # steps of reference asked for at once when some are missing
RECENT_STEPS = 256  # realtime: messages kept per neighbour, so a robot that fell behind still finds step k
OWN_HISTORY_STEPS = 2000  # realtime: a robot's own zhat1 kept, for the zero-order-hold shift
AGE_BIN_S = 1e-4  # realtime: width of a bin of the neighbour-age histogram a robot reports [s]
AGE_BINS = 10_000  # ... and how many bins (ages past 1 s go in the last)
# realtime: a robot this far behind its tick (it was frozen, or down while it restarted) jumps to the current tick
# and takes its estimates from its neighbours', as a joiner does, instead of replaying the steps it missed late (a
# VM's stalls of 50-100 ms are caught up as before)
FREEZE_JUMP_S = 0.25
FRESH_SEED_WAIT_S = 0.5  # ... waiting this long at most for a neighbour's message of the current tick to seed from

# ---- supervision (the launcher) --------------------------------------------------------------------------------
SUPERVISE_POLL_S = 0.05  # how often the launcher looks at its children
JOIN_POLL_S = 0.1  # ... while it waits for them to join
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
HOLE_CHECK_S = 0.5  # how often the launcher looks for samples it missed (lost while the router was away)
LOSS_LEAD_S = 0.2  # realtime: a robot lost takes effect this long after it was noticed (no robot is there yet)
ACTIVATION_LOOKAHEAD_STEPS = 200  # an absent robot due to become active this close ahead is taken out

ROUTER_PROBE_S = 2.0  # swarm run --resume: the run's own router not answering within this is started again
ROUTER_LINGER_S = 3.0  # the router of a run (swarm run's own) ends this long after the run's last process did
ROUTER_POLL_S = 0.5  # ... which it looks at this often
FORKSERVER_EXIT_S = 5.0  # the fork server ends this long after its input closed (it is killed after)

# ---- the reference and the topology manager ---------------------------------------------------------------------
REFERENCE_BATCH_STEPS = 50  # steps per reference message
REFERENCE_PREVIEW_S = 0.5  # realtime: how long ahead of time each batch goes out
REFERENCE_MAX_REPLY_STEPS = 1000  # steps served by one query
STATE_REPUBLISH_S = 1.0  # the planner state again, now and then, for a launcher that missed it (router restart)
VIEWER_POLL_S = 0.25  # the viewer waits this long for a complete frame before it looks at the run again
PARTITION_POLL_S = 0.2  # how often the topology manager looks whether it still hears every robot

# ---- a ROS 2 robot ------------------------------------------------------------------------------------------------
STALE_PERIODS = 5  # a pose older than this many control periods stops the robot until a fresh one comes


def keep_sent_steps(robots: int, checkpoint_every: int) -> int:
    """How many of its own step messages a robot keeps for neighbours that missed one or restart. A restarted
    robot replays from the newest step at which every robot has a checkpoint; in lockstep neighbours are at most
    one step apart, so no live robot is more than (robots + checkpoint_every) steps past that point, twice that
    while a restarted robot replays."""
    return max(256, 2 * (robots + checkpoint_every) + 64)

# ---- the safety filter's sensing (agents.robot.sensing) ----------------------------------------------------------
TRACK_LEAD_S = 2.0  # a robot is tracked (waited for, in lockstep) from this far out: sensing_range + 2 v_max x this
SENSE_MAX_AGE_S = 0.5  # realtime: a sensed pose older than this [s] of the run's time is dropped, and counted
