"""The network as a model (a scenario's `[network]`): messages that come late, that do not come, and robots that
send only when what they would send has moved (numpy and the standard library only; docs/network.md).

Every directed link (sender i -> receiver j) of the scenario's graphs carries robot i's exchanged values (the
first N_EXCHANGED state rows). A message sent at step s is read by j from step s + delay_steps on, unless it is
lost; j holds the newest message it has from i and uses it until a newer one arrives. A held message older than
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
# The model runs in the simulator and in sweeps only, so far: a distributed run of such a scenario would silently
# run over the real network, not the modelled one, so `swarm run` and `swarm.run` refuse it with this line.
NOT_DISTRIBUTED = ("[network]: the network model runs in swarm simulate and swarm sweep only; swarm run does not "
                   "reproduce it yet (take [network] out to run over the real network)")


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

    delay_steps: int = 0
    loss: float = 0.0
    bursts: Bursts | None = None
    trigger: Trigger | None = None
    seed: int = 0
    max_age_steps: int = 1000  # a held message older than this is not read: the link is unheard

    @property
    def ideal(self) -> bool:
        return self.delay_steps == 0 and self.loss == 0.0 and self.bursts is None and self.trigger is None


_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64 arrays (wrapping arithmetic)."""
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


def draws(seed: int, stream: int, senders, receivers, step: int) -> np.ndarray:
    """Uniform draws in [0, 1), one per link (sender id, receiver id) at `step`: the same numbers in the
    simulator and in a robot process, whatever else is asked."""
    with np.errstate(over="ignore"):
        s = np.asarray(senders, dtype=np.uint64)
        r = np.asarray(receivers, dtype=np.uint64)
        key = _mix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) ^ _mix(np.uint64(stream) + np.uint64(0x9E3779B97F4A7C15)))
        x = _mix(key ^ _mix(s * np.uint64(0x100000001B3) ^ (r << np.uint64(32)) ^ np.uint64(step)))
        return (x >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


class LinkState:
    """The network between the robots of one run as the simulator steps it: what each sender last sent, the
    messages in flight (the last delay_steps + 1 steps of what was sent), each link's held message and its
    Gilbert-Elliott state, and the counts of metrics.json's `network`.

    Links are directed (sender index, receiver index) pairs over robot file order; `ids` are the robot ids the
    draws are keyed by. `links(nb)` gives each edge of a neighbourhood its link (the union of the scenario's
    graphs is registered up front, so a link's chain runs whether its edge is in use or not)."""

    def __init__(self, net: Network, ids, initial: np.ndarray, pairs: list[tuple[int, int]]):
        n = initial.shape[1]
        self.net, self.ids = net, np.asarray(ids, dtype=np.int64)
        self.pairs = sorted(set(pairs))
        self.index = {p: e for e, p in enumerate(self.pairs)}
        self.send_of = np.array([p[0] for p in self.pairs], dtype=np.int64)
        self.recv_of = np.array([p[1] for p in self.pairs], dtype=np.int64)
        L = len(self.pairs)
        self.last_sent = initial[:N_EXCHANGED].copy()  # (q, n): the initial state is known to all
        self.last_step = np.zeros(n, dtype=np.int64)
        depth = net.delay_steps + 1
        self.flight = np.zeros((depth, N_EXCHANGED, n))  # what was sent at step s, at s % depth
        self.flight_sent = np.zeros((depth, n), dtype=bool)
        self.held = initial[:N_EXCHANGED][:, self.send_of].copy()  # (q, L)
        self.held_step = np.zeros(L, dtype=np.int64)
        self.bad = np.zeros(L, dtype=bool)
        self.own_zhat1 = np.zeros((net.max_age_steps + 1, n))  # each robot's zhat1 at its last steps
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

    def send(self, k: int, exchanged: np.ndarray, active: np.ndarray | None) -> None:
        """Step k's sending: every robot in the team sends its exchanged values (with the trigger: those whose
        values moved past the threshold, or whose silence is up)."""
        net = self.net
        on = np.ones(exchanged.shape[1], dtype=bool) if active is None else active
        if net.trigger is None:
            go = on.copy()
        else:
            moved = np.abs(exchanged - self.last_sent).max(axis=0) > net.trigger.threshold
            go = on & (moved | (k - self.last_step >= net.trigger.max_silence_steps) | (k == 0))
            self.suppressed += on & ~go
        self.last_sent[:, go] = exchanged[:, go]
        self.last_step[go] = k
        self.sent += go
        slot = k % len(self.flight)
        self.flight[slot] = exchanged
        self.flight_sent[slot] = go

    def deliver(self, k: int, in_use: np.ndarray) -> None:
        """The messages sent at step k - delay_steps reach their links at step k, or are lost. Every link is
        listened to (a robot that gains a neighbour at a switch holds its newest message at once), but only the
        links `in_use` (L,) bool, the current graph's, are counted."""
        net = self.net
        s = k - net.delay_steps
        if s < 0:
            return
        senders, receivers = self.ids[self.send_of], self.ids[self.recv_of]
        loss = np.full(len(self.pairs), net.loss)
        if net.bursts is not None:  # the chain steps at every send step, whether a message is on the link or not
            b = net.bursts
            u = draws(net.seed, BURST_STREAM, senders, receivers, s)
            self.bad = np.where(self.bad, u >= b.leave, u < b.enter)
            loss = np.where(self.bad, b.loss, net.loss)
        slot = s % len(self.flight)
        on_link = self.flight_sent[slot][self.send_of]
        lost = on_link & (draws(net.seed, LOSS_STREAM, senders, receivers, s) < loss)
        got = on_link & ~lost
        self.held[:, got] = self.flight[slot][:, self.send_of[got]]
        self.held_step[got] = s
        np.add.at(self.received, self.recv_of[got & in_use], 1)
        np.add.at(self.missed, self.recv_of[lost & in_use], 1)

    def record_own(self, k: int, zhat1: np.ndarray) -> None:
        self.own_zhat1[k % len(self.own_zhat1)] = zhat1

    def sums(self, k: int, nb: Neighbourhood, links: np.ndarray, zhat1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(sums (q, n), degree (n,)) over the held messages, slot by slot in the order of `neighbour_sums` (so
        an ideal network gives its bits): a message of an earlier step with the zhat1 correction, one older than
        max_age_steps left out."""
        acc = np.zeros((N_EXCHANGED, nb.n))
        degree = np.zeros(nb.n)
        counts = np.diff(nb.indptr)
        for d in range(int(counts.max()) if len(counts) else 0):
            rows = np.flatnonzero(counts > d)
            pos = nb.indptr[rows] + d
            link = links[pos]
            step = self.held_step[link]
            age = k - step
            w = np.where(age <= self.net.max_age_steps, nb.weight[pos], 0.0)
            values = self.held[:, link]
            late = age > 0
            if late.any():
                values = values.copy()
                then = self.own_zhat1[step[late] % len(self.own_zhat1), rows[late]]
                values[ZHAT1, late] += zhat1[rows[late]] - then
            acc[:, rows] += values * w
            degree[rows] += w
        return acc, degree

    def figures(self, ids) -> dict:
        """metrics.json's `network`: per robot id, what it sent, what its trigger held back, what reached it and
        what it missed."""
        return {str(rid): {"sent": int(self.sent[j]), "suppressed": int(self.suppressed[j]),
                           "received": int(self.received[j]), "missed": int(self.missed[j])}
                for j, rid in enumerate(ids)}
