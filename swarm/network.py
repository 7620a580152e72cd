"""The network as a model (a scenario's `[network]`): messages that come late, that do not come, and robots that
send only when what they would send has moved (numpy and the standard library only; docs/network.md).

Every directed link (sender i -> receiver j) of the scenario's graphs carries robot i's exchanged values (the
first N_EXCHANGED state rows) while its edge is in j's graph: a message sent at step s is read by j from step
s + delay_steps on, unless it is lost or the edge was out of j's graph at s or is at s + delay_steps (a robot
hears only the neighbours it subscribes to, so a robot process decides each delivery alone, from the messages it
took); j holds the newest message it has from i and uses it until a newer one arrives, and forgets it when the
edge leaves its graph. A held message older than
the current step is read with the realtime robot's correction of zhat1 (its own zhat1 now less its own zhat1 at
the message's step, swarm agents' `Realtime.gather`), and one older than max_age_steps is not read at all: the
link counts as unheard (it leaves the robot's sums and its degree for that step).

Every random decision is a pure function of (seed, sender id, receiver id, step): a loss draw, and a
Gilbert-Elliott chain per link stepped once per step, so a decision does not depend on which other links exist
or in which order they are asked about. With the trigger, robot i sends at step k only if one of its exchanged
values moved more than `threshold` from what it last sent, or `max_silence_steps` have passed; its neighbours
hold what it last sent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.law import N_EXCHANGED, ZHAT1, Neighbourhood

LOSS_STREAM, BURST_STREAM = 1, 2  # the two independent draws of a link at a step
NEVER = -(1 << 60)  # the step of a link that holds nothing: older than any max_age_steps


@dataclass(frozen=True)
class Bursts:
    """Gilbert-Elliott loss: each link is good or bad, enters the bad state with probability `enter` per step and
    leaves it with `leave`; a message is lost with the network's `loss` in the good state, with `loss` here in
    the bad one. Mean burst: 1 / leave steps; the bad state's share: enter / (enter + leave)."""

    enter: float
    leave: float
    loss: float = 1.0


@dataclass(frozen=True)
class Trigger:
    """Event-triggered sending: a robot sends when a value moved more than `threshold` (max-norm over its
    exchanged values) from what it last sent, or after `max_silence_steps` without sending."""

    threshold: float
    max_silence_steps: int


@dataclass(frozen=True)
class Network:
    """A scenario's `[network]`. The defaults are the ideal network (every message read at its own step)."""

    delay_steps: int = 0  # every link's, but those of edge_delays
    loss: float = 0.0
    bursts: Bursts | None = None
    trigger: Trigger | None = None
    seed: int = 0
    max_age_steps: int = 1000  # a held message older than this is not read: the link is unheard
    edge_delays: tuple[tuple[int, int, int], ...] = ()  # (robot id, robot id, steps): both ways of that edge

    @property
    def max_delay(self) -> int:
        return max([self.delay_steps, *(d for _, _, d in self.edge_delays)])

    def delay_of(self, sender: int, receiver: int) -> int:
        """The delay [steps] of the link sender -> receiver (robot ids)."""
        for a, b, d in self.edge_delays:
            if {a, b} == {sender, receiver}:
                return d
        return self.delay_steps

    def refused_in_realtime(self) -> str | None:
        """Why a realtime run cannot have this network (None: it can). A realtime run meets the real network:
        its delay and loss are the wire's, so a modelled one on top would go unreproduced; the trigger applies."""
        modelled = [name for name, on in (("delay_steps", self.max_delay > 0), ("loss", self.loss > 0),
                                           ("bursts", self.bursts is not None)) if on]
        if not modelled:
            return None
        return (f"[network] {', '.join(modelled)}: a realtime run meets the real network's delay and loss, which "
                f"the model would not reproduce (run it in lockstep, which does, or keep only network.trigger)")

    @property
    def ideal(self) -> bool:
        return self.max_delay == 0 and self.loss == 0.0 and self.bursts is None and self.trigger is None


_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64 arrays (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


def draws(seed, stream: int, senders, receivers, step) -> np.ndarray:
    """Uniform draws in [0, 1), one per link (sender id, receiver id) at `step` (each of seed and step one value,
    or one per link): the same numbers in the simulator and in a robot process, whatever else is asked."""
    with np.errstate(over="ignore"):
        s = np.asarray(senders, dtype=np.uint64)
        r = np.asarray(receivers, dtype=np.uint64)
        seeds = np.asarray(seed, dtype=np.uint64)
        key = _mix(seeds ^ _mix(np.uint64(stream) + np.uint64(0x9E3779B97F4A7C15)))
        x = _mix(key ^ _mix(s * np.uint64(0x100000001B3) ^ (r << np.uint64(32)) ^ np.asarray(step, dtype=np.uint64)))
        return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


IDEAL = Network()


class LinkState:
    """The network between the robots of one run (or of a batch of variants side by side) as the simulator steps
    it: what each sender last sent, the messages in flight (what was sent over the last steps), each link's held
    message and its Gilbert-Elliott state, and the counts of metrics.json's `network`.

    Links are directed (sender column, receiver column) pairs; `ids` (one per column) are the robot ids the draws
    are keyed by; `nets[b]` is the network of the variant of columns b*m .. (b+1)*m - 1 (None: the ideal one, the
    same bits as no network). The union of the graphs' links is registered up front, so a link's chain runs whether
    its edge is in use or not (it depends on the draws alone); `links(nb)` gives each edge of a neighbourhood its
    link and which links are in use."""

    def __init__(self, nets: list[Network | None], m: int, ids, initial: np.ndarray, pairs: list[tuple[int, int]]):
        n = initial.shape[1]
        self.ids = np.asarray(ids, dtype=np.int64)
        self.pairs = sorted(set(pairs))
        self.index = {p: e for e, p in enumerate(self.pairs)}
        self.send_of = np.array([p[0] for p in self.pairs], dtype=np.int64)
        self.recv_of = np.array([p[1] for p in self.pairs], dtype=np.int64)
        self.every = np.arange(len(self.pairs))
        nets = [IDEAL if net is None else net for net in nets]
        of_link = [nets[c // m] for c in self.send_of]
        of_sender = [nets[c // m] for c in range(n)]
        self.delay = np.array([net.delay_of(int(self.ids[i]), int(self.ids[j]))
                               for net, (i, j) in zip(of_link, self.pairs)], dtype=np.int64)
        self.loss = np.array([net.loss for net in of_link])
        self.seed = np.array([net.seed for net in of_link], dtype=np.uint64)
        self.max_age = np.array([net.max_age_steps for net in of_link], dtype=np.int64)
        self.bursty = np.array([net.bursts is not None for net in of_link], dtype=bool)
        burst = [net.bursts or Bursts(1.0, 1.0, 0.0) for net in of_link]
        self.enter, self.leave = np.array([b.enter for b in burst]), np.array([b.leave for b in burst])
        self.bad_loss = np.array([b.loss for b in burst])
        # without a trigger a robot sends at every step: no value moves by more than -inf
        self.threshold = np.array([-np.inf if net.trigger is None else net.trigger.threshold for net in of_sender])
        self.silence = np.array([0 if net.trigger is None else net.trigger.max_silence_steps for net in of_sender],
                                dtype=np.int64)
        self.last_sent = initial[:N_EXCHANGED].copy()  # (q, n): the initial state is known to all
        self.last_step = np.zeros(n, dtype=np.int64)
        depth = int(self.delay.max(initial=0)) + 1
        self.flight = np.zeros((depth, N_EXCHANGED, n))  # what was sent at step s, at s % depth
        self.flight_sent = np.zeros((depth, n), dtype=bool)
        self.flight_in_use = np.zeros((depth, len(self.pairs)), dtype=bool)  # its edge in the graph at the send
        self.held = initial[:N_EXCHANGED][:, self.send_of].copy()  # (q, L)
        self.held_step = np.zeros(len(self.pairs), dtype=np.int64)
        self.bad = np.zeros(len(self.pairs), dtype=bool)
        self.own_zhat1 = np.zeros((int(self.max_age.max(initial=0)) + 1, n))  # each robot's zhat1 of its last steps
        self.sent = np.zeros(n, dtype=np.int64)
        self.suppressed = np.zeros(n, dtype=np.int64)
        self.received = np.zeros(n, dtype=np.int64)
        self.missed = np.zeros(n, dtype=np.int64)

    def links(self, nb: Neighbourhood) -> tuple[np.ndarray, np.ndarray]:
        """((E,) the link of each edge of `nb` in CSR order (receiver j, sender src), (L,) which links it uses)."""
        recv = np.repeat(np.arange(nb.n), np.diff(nb.indptr))
        of_edge = np.array([self.index[(int(i), int(j))] for i, j in zip(nb.src, recv)], dtype=np.int64)
        in_use = np.zeros(len(self.pairs), dtype=bool)
        in_use[of_edge] = True
        return of_edge, in_use

    def send(self, k: int, exchanged: np.ndarray, active: np.ndarray | None, in_use: np.ndarray) -> None:
        """Step k's sending: every robot in the team sends its exchanged values (with the trigger: those whose
        values moved past the threshold, or whose silence is up), on the links `in_use` (L,) bool."""
        on = np.ones(exchanged.shape[1], dtype=bool) if active is None else active
        moved = np.abs(exchanged - self.last_sent).max(axis=0) > self.threshold
        go = on & (moved | (k - self.last_step >= self.silence) | (k == 0))
        self.suppressed += on & ~go
        self.last_sent[:, go] = exchanged[:, go]
        self.last_step[go] = k
        self.sent += go
        slot = k % len(self.flight)
        self.flight[slot] = exchanged
        self.flight_sent[slot] = go
        self.flight_in_use[slot] = in_use

    def deliver(self, k: int, in_use: np.ndarray) -> None:
        """The messages sent at step k - delay reach their links at step k, or are lost: on the links `in_use`
        (L,) bool, the current graph's, that were in use at the send too. A link out of use holds nothing."""
        s = k - self.delay
        due = s >= 0
        s = np.maximum(s, 0)
        senders, receivers = self.ids[self.send_of], self.ids[self.recv_of]
        loss = self.loss
        if self.bursty.any():  # each chain steps at every send step, whether a message is on the link or not
            u = draws(self.seed, BURST_STREAM, senders, receivers, s)
            step_chain = self.bursty & due
            self.bad = np.where(step_chain, np.where(self.bad, u >= self.leave, u < self.enter), self.bad)
            loss = np.where(self.bad, self.bad_loss, self.loss)
        slot = s % len(self.flight)
        on_link = due & in_use & self.flight_sent[slot, self.send_of] & self.flight_in_use[slot, self.every]
        lost = on_link & (draws(self.seed, LOSS_STREAM, senders, receivers, s) < loss)
        got = on_link & ~lost
        self.held_step[~in_use] = NEVER
        self.held[:, got] = self.flight[slot[got], :, self.send_of[got]].T
        self.held_step[got] = s[got]
        np.add.at(self.received, self.recv_of[got], 1)
        np.add.at(self.missed, self.recv_of[lost], 1)

    def record_own(self, k: int, zhat1: np.ndarray) -> None:
        self.own_zhat1[k % len(self.own_zhat1)] = zhat1

    def sums(self, k: int, nb: Neighbourhood, links: np.ndarray, zhat1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sums (q, n), degree (n,)) over the held messages, slot by slot in the order of `neighbour_sums` (so
        an ideal network gives its bits): a message of an earlier step with the zhat1 correction, one older than
        its link's max_age_steps left out."""
        acc = np.zeros((N_EXCHANGED, nb.n))
        degree = np.zeros(nb.n)
        counts = np.diff(nb.indptr)
        for d in range(int(counts.max()) if len(counts) else 0):
            rows = np.flatnonzero(counts > d)
            pos = nb.indptr[rows] + d
            link = links[pos]
            step = self.held_step[link]
            age = k - step
            w = np.where(age <= self.max_age[link], nb.weight[pos], 0.0)
            values = self.held[:, link]
            late = age > 0
            if late.any():
                then = self.own_zhat1[step[late] % len(self.own_zhat1), rows[late]]
                values[ZHAT1, late] += zhat1[rows[late]] - then
            acc[:, rows] += values * w
            degree[rows] += w
        return acc, degree

    def figures(self, ids, cols: slice = slice(None)) -> dict:
        """metrics.json's `network` of the robots of columns `cols`: per robot id, what it sent, what its trigger
        held back, what reached it and what it missed."""
        return {str(rid): {"sent": int(a), "suppressed": int(b), "received": int(c), "missed": int(d)}
                for rid, a, b, c, d in zip(ids, self.sent[cols], self.suppressed[cols], self.received[cols],
                                           self.missed[cols])}
