"""Benchmark: what mutual TLS and the router's access control cost a lockstep swarm, measured here, now.

    python -m swarm.benchmarks.secure_speed [--steps 6000] [--rounds 3]

`paper-fixed` in lockstep, embedded router, plain TCP against `--secure` (a folder from `swarm secure init`: every
process on TLS with its own certificate, the router checking each message against the access control), the two
alternating so that a noisy moment hits both; prints the best steps/s of each and the cost.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from agents.launcher.config import RunConfig
from agents.launcher.launcher import Launcher
from swarm.scenarios import load_scenario
from swarm.wire.secure import init


def lockstep(scn, secure: Path | None, namespace: str) -> float:
    with tempfile.TemporaryDirectory() as d:
        launcher = Launcher(RunConfig(scn, Path(d), secure=secure, namespace=namespace))
        _, wall, _ = launcher.run()
    return scn.steps / wall


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=6000)
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args(argv)
    scn = load_scenario("paper-fixed").with_duration(a.steps * 0.001)
    with tempfile.TemporaryDirectory() as d:
        secure = Path(d)
        init(scn, "bench", secure)
        plain, tls = [], []
        for _ in range(a.rounds):
            plain.append(lockstep(scn, None, "bench"))
            tls.append(lockstep(scn, secure, "bench"))
    print(f"paper-fixed lockstep, {a.steps} steps, best of {a.rounds}: tcp {max(plain):,.0f} steps/s, "
          f"tls + access control {max(tls):,.0f} steps/s, cost {1 - max(tls) / max(plain):.1%}")


if __name__ == "__main__":
    main()
