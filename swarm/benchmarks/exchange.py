"""The baseline of the lockstep benchmark: a bare zenoh lockstep exchange with no control work.

N processes on a chain graph, all clients of one router on loopback; each step every process publishes a ~100-byte
msgpack message and waits for its neighbours' message of the same step. Run as a module for a quick figure:

    python -m swarm.benchmarks.exchange --processes 5 --steps 3000 [--delivery direct|thread|both]

How a message reaches the worker's Python (`--delivery`): `direct` (the baseline the speed targets were set
against) runs the subscriber's callback on zenoh's network thread (`Callback(..., indirect=False)`); `thread` is
a plain callable, run on a Python thread of the subscriber's own, as every swarm process now subscribes. Both are
printed by the swarm's benchmarks, so that a ratio to the first is never read as a ratio to the second.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import msgpack
import zenoh

from swarm.keys import Keys
from swarm.transport import free_loopback_endpoint, open_client, open_router


DELIVERIES = ("direct", "thread")


def worker(endpoint: str, namespace: str, me: int, n: int, steps: int, delivery: str = "direct") -> None:
    keys = Keys(namespace)
    nbrs = [i for i in (me - 1, me + 1) if 0 <= i < n]
    cond = threading.Condition()
    got: dict[int, set[int]] = {}

    def on(sample: zenoh.Sample) -> None:
        m = msgpack.unpackb(sample.payload.to_bytes())
        with cond:
            got.setdefault(m["k"], set()).add(m["id"])
            cond.notify_all()

    with open_client(endpoint) as s:
        handler = zenoh.handlers.Callback(on, indirect=False) if delivery == "direct" else on
        subs = [s.declare_subscriber(keys.robot_state(i), handler) for i in nbrs]
        pub = s.declare_publisher(keys.robot_state(me), congestion_control=zenoh.CongestionControl.BLOCK)
        start = threading.Event()
        go = s.liveliness().declare_subscriber(keys.alive("start"), lambda smp: start.set(), history=True)
        token = s.liveliness().declare_token(keys.alive("robot", me))
        if not start.wait(60):
            raise SystemExit("no start signal")
        t0, cpu0 = time.perf_counter(), time.process_time()
        body = {"v": 1, "t": "state", "id": me, "x": [0.1, 0.2, 0.3, 0.4], "p": [1.0, 2.0, 3.0]}
        for k in range(steps):
            body["k"] = k
            pub.put(msgpack.packb(body))
            with cond:
                while not got.get(k, set()).issuperset(nbrs):
                    if not cond.wait(10):
                        raise SystemExit(f"worker {me}: stuck at step {k}")
                got.pop(k, None)
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        s.put(keys.robot_report(me), msgpack.packb({"id": me, "elapsed": elapsed, "cpu": cpu}))
        del subs, go, token


def bare_exchange(processes: int, steps: int, delivery: str = "direct") -> float:
    """Steps per second of the slowest process of a bare lockstep exchange."""
    return bare_exchange_stats(processes, steps, delivery)[0]


def bare_exchange_stats(processes: int, steps: int, delivery: str = "direct") -> tuple[float, float]:
    """(steps per second of the slowest process, CPU seconds per process-step: the workers' own, from their first
    step to their last, plus the router's over the same run, which is this process's)."""
    endpoint = free_loopback_endpoint()
    keys = Keys(f"bench-{processes}")
    elapsed: dict[int, float] = {}
    cpu: dict[int, float] = {}
    alive: set[str] = set()
    cond = threading.Condition()

    def on_report(sample: zenoh.Sample) -> None:
        m = msgpack.unpackb(sample.payload.to_bytes())
        with cond:
            elapsed[m["id"]] = m["elapsed"]
            cpu[m["id"]] = m["cpu"]
            cond.notify_all()

    def on_alive(sample: zenoh.Sample) -> None:
        with cond:
            alive.add(str(sample.key_expr))
            cond.notify_all()

    with open_router([endpoint]) as s:
        rep = s.declare_subscriber(keys.all_reports, on_report)
        liv = s.liveliness().declare_subscriber(keys.alive_robots, on_alive, history=True)
        procs = [
            subprocess.Popen([sys.executable, "-m", "swarm.benchmarks.exchange", "--worker", str(i), "--processes",
                              str(processes), "--steps", str(steps), "--connect", endpoint, "--namespace", keys.ns,
                              "--delivery", delivery])
            for i in range(processes)
        ]
        try:
            with cond:
                if not cond.wait_for(lambda: len(alive) == processes, 60):
                    raise RuntimeError("bare exchange: workers did not join")
            router_cpu = time.process_time()
            token = s.liveliness().declare_token(keys.alive("start"))
            with cond:
                if not cond.wait_for(lambda: len(elapsed) == processes, 600):
                    raise RuntimeError("bare exchange: workers did not finish")
            router_cpu = time.process_time() - router_cpu
            del token
        finally:
            for p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        del rep, liv
    return steps / max(elapsed.values()), (sum(cpu.values()) + router_cpu) / (processes * steps)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--processes", type=int, default=5)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--worker", type=int, default=None)
    p.add_argument("--connect", default="")
    p.add_argument("--namespace", default="bench")
    p.add_argument("--delivery", choices=[*DELIVERIES, "both"], default="direct")
    a = p.parse_args(argv)
    if a.worker is not None:
        worker(a.connect, a.namespace, a.worker, a.processes, a.steps, a.delivery)
        return
    for delivery in DELIVERIES if a.delivery == "both" else (a.delivery,):
        rate, cpu = bare_exchange_stats(a.processes, a.steps, delivery)
        print(f"{a.processes} processes, {delivery} delivery: {rate:,.0f} steps/s, {cpu * 1e6:.0f} us of CPU per "
              f"process-step (router included)", flush=True)


if __name__ == "__main__":
    main()
