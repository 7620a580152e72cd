import copy
import fcntl
import json
import os
import sys
import tempfile
import threading
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from procs import Proc, start_router

from swarm.scenarios import builtin_text
from swarm.wire.transport import free_loopback_endpoint

# test modules whose every test starts processes (robots, routers, servers, browsers): the suite's slow part.
# `python3 -m pytest -m "not processes"` runs the rest (the core, the wire, the parts held alone): 114 s on the 2-core
# machine serially (2026-12-22), 92 s on two workers (2026-12-23)
PROCESS_MODULES = {"test_distributed", "test_faults", "test_hosts", "test_membership_runs", "test_secure",
                   "test_ros2", "test_viewer", "test_forkserver", "test_benchmarks", "test_freeze", "test_sweep", "test_resume", "test_sites",
                   "test_network_runs"}


def pytest_collection_modifyitems(items):
    for item in items:
        if item.module.__name__.rpartition(".")[2] in PROCESS_MODULES:
            item.add_marker(pytest.mark.processes)


# The suite runs on two workers (pytest-xdist, pyproject's addopts: a file to a worker), so a test paced by the
# wall clock (marked `realtime`: its runs' bounds were measured on a quiet machine) could run beside another. Two
# rules keep its machine as quiet as that: the realtime tests run one at a time (a file lock both workers take,
# REALTIME_LOCK), and every other test runs at NICE_BESIDE_REALTIME, the processes it starts too (they inherit it,
# and the session each `swarm` command starts in is set to it: procs.session_niceness), so that a realtime run's
# robots get the CPU when they wake. Only root can lower a niceness again (the next realtime test); elsewhere every
# test keeps the priority it had. Seen without the lock: range-limited's realtime run split its graph beside
# another realtime test; with the processes' niceness but not their sessions', a freeze run's pace 0.854 against
# its fault-free partner's 0.896 (test_freeze).
NICE_BESIDE_REALTIME = 10
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID", "x")
REALTIME_LOCK = Path(tempfile.gettempdir()) / f"swarm-tests-realtime-{_RUN}"
_held: list = []  # this worker's locks while its test runs, the last taken first


def _lock(path: Path, how: int) -> None:
    f = open(path, "a")
    fcntl.flock(f, how)
    _held.append(f)


def _unlock() -> None:
    f = _held.pop()
    fcntl.flock(f, fcntl.LOCK_UN)
    f.close()


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """Before the test's fixtures (a module's or the session's run is made by its first test): its niceness and
    its locks."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    realtime = item.get_closest_marker("realtime") is not None
    if os.geteuid() == 0:
        os.setpriority(os.PRIO_PROCESS, 0, 0 if realtime else NICE_BESIDE_REALTIME)
    if realtime:
        _lock(REALTIME_LOCK, fcntl.LOCK_EX)  # until the other worker's realtime test is over


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item, nextitem):
    """After the test's own fixtures are gone: the locks go to the other worker."""
    while _held:
        _unlock()


def builtin_doc(name: str, duration: float | None = None) -> dict:
    """A built-in scenario as a fresh TOML document (dict) to change, run for `duration` seconds if given."""
    doc = copy.deepcopy(tomllib.loads(builtin_text(name)))
    if duration is not None:
        doc["duration"] = duration
    return doc


@pytest.fixture
def paper_doc():
    """The paper-switching scenario as a fresh TOML document (dict) to mutate."""
    return copy.deepcopy(tomllib.loads(builtin_text("paper-switching")))


def seven_robot_doc(duration=2.0):
    """7 robots, two informed with different a_j, per-edge weights, three graphs on a repeating schedule."""
    robots = []
    offsets = [(2.0, 0.0), (1.2, 1.6), (-0.4, 2.0), (-1.8, 0.9), (-1.8, -0.9), (-0.4, -2.0), (1.2, -1.6)]
    starts = [(5.0, -8.0, 0.9), (-2.0, -6.0, -0.4), (-6.0, -12.0, 1.4), (0.0, -17.0, -1.0), (6.0, -14.0, 2.2),
              (9.0, -9.0, 0.2), (-4.0, -3.0, -1.6)]
    for k in range(7):
        r = {"id": 10 + k, "offset": list(offsets[k]), "initial": list(starts[k])}
        if k == 0:
            r["informed"] = 2.0
        if k == 4:
            r["informed"] = 1.5
        robots.append(r)
    ids = [r["id"] for r in robots]
    ring = [[ids[k], ids[(k + 1) % 7]] for k in range(7)]
    star = [[ids[3], i, 1.5] for i in ids if i != ids[3]]
    chain = [[ids[k], ids[k + 1], 1.0 + 0.25 * k] for k in range(6)]
    return {
        "name": "seven-three-graphs",
        "duration": duration,
        "dt": 0.001,
        "record_interval": 0.01,
        "gains": {"k1": 2.5, "rho1": 2.0, "rho2": 3.0},
        "reference": {"v0": {"mean": 4.0, "terms": [[0.5, 0.7, 0.0]]}, "omega0": 0.4, "initial": [0.0, -10.0, 0.3]},
        "robots": robots,
        "topology": {
            "weight": 2.0,
            "schedule": [[0.0, "ring"], [0.3, "star"], [0.55, "chain"]],
            "period": 0.8,
            "graphs": {"ring": ring, "star": star, "chain": chain},
        },
    }


@pytest.fixture
def seven_doc():
    return seven_robot_doc()


# The suite's realtime scenario: paper-fixed at 100 Hz with a boundary layer.
#
# Realtime runs assert the wall-clock pace, so they must run where every machine of our kind keeps it with room
# to spare. At dt = 10 ms five robots use about 0.4 of this machine's 2 cores (18.8 CPU-s for a 40 s run, the
# launcher's router included); a machine twice as slow uses about 0.8, still more than twice the headroom, and a
# stall of the VM (50-100 ms) is caught up within a few steps. At the paper's dt = 1 ms the same swarm needs 1.5
# cores here and more than 2 on a machine half as fast, which then runs at 0.7-0.8 of real time: that is a
# benchmark (swarm.benchmarks), not a test. With exact sign() dt = 10 ms chatters (formation error 0.3 m after
# 60 s); boundary_layer = 0.1 settles (simulate: 0.014 m / 0.0018 rad / 0.0085 m at 30 s, settled from 22 s).
REALTIME_BOUNDS = {"centroid_error": 0.1, "heading_error": 0.02, "formation_error": 0.15}  # m, rad, m


def realtime_doc(duration=40.0):
    doc = builtin_doc("paper-fixed", duration)
    doc.update(name="paper-fixed-100hz", dt=0.01)
    doc["gains"]["boundary_layer"] = 0.1
    return doc


def realtime_scenario_file(folder: Path, duration=40.0) -> Path:
    """The suite's realtime scenario as a TOML file in `folder`."""
    from swarm.scenarios import parse_scenario_data, scenario_to_toml

    f = folder / "paper-fixed-100hz.toml"
    f.write_text(scenario_to_toml(parse_scenario_data(realtime_doc(duration))))
    return f


def realtime_run(scenario, out, *extra) -> dict:
    """A realtime `swarm run` of `scenario` into `out`; its metrics (it must succeed)."""
    run = Proc("run", "--viewer", "none", scenario, "--mode", "realtime", "--json", "--out", out, *extra)
    code, stdout, err = run.finish(timeout_s=180)
    assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert m["mode"] == "realtime"
    return m


# The suite's 40 s realtime runs of test modules of their own, two at a time: a pair uses about 0.8 of the 2 cores
# (see above), and keeps the pace as test_freeze's pairs do; with one and with two busy loops (`yes`) beside it the
# plain run took 40.39 and 40.31 s of wall time for its 40 s, 34 and 4 late steps of 20,000 (2026-12-18, 2-core VM),
# where its test allows 44 s. A test asks for its run by name and gets it with its partner's run started beside it
# (a test run alone costs one run's time, as before; the whole suite saves two).
REALTIME_RUNS = {
    "plain": (),
    "receive window 0": ("--receive-window", "0"),
    "robot 3 killed at 20 s": ("--fault", "kill:robot-3@20"),
    "robot 3 dropped at 20 s": ("--on-failure", "drop", "--fault", "kill:robot-3@20"),
}
REALTIME_PAIRS = (("plain", "receive window 0"), ("robot 3 killed at 20 s", "robot 3 dropped at 20 s"))


class RealtimeRuns:
    """run(name) -> (metrics, run folder) of REALTIME_RUNS[name], run once per suite; a failed run fails every
    test that asks for it, with its error."""

    def __init__(self, base: Path):
        self.base, self.lock, self.done = base, threading.Lock(), {}

    def _run(self, name: str):
        folder = self.base / name.replace(" ", "-")
        folder.mkdir()
        return realtime_run(realtime_scenario_file(folder), folder / "run", *REALTIME_RUNS[name]), folder / "run"

    def __call__(self, name: str):
        with self.lock:
            if name not in self.done:
                pair = next(p for p in REALTIME_PAIRS if name in p)
                with ThreadPoolExecutor(max_workers=2) as pool:
                    futures = {n: pool.submit(self._run, n) for n in pair}
                for n, f in futures.items():
                    self.done[n] = f.exception() or f.result()
            got = self.done[name]
        if isinstance(got, BaseException):
            raise got
        return got


@pytest.fixture(scope="session")
def realtime_runs(tmp_path_factory):
    return RealtimeRuns(tmp_path_factory.mktemp("realtime"))


@pytest.fixture
def router():
    """An external `swarm router` on a free loopback port, for runs with --connect; stopped afterwards."""
    r = start_router(free_loopback_endpoint())
    try:
        yield r.endpoint
    finally:
        r.kill_group()
        r.finish(timeout_s=5)


# ---- a leaked zenoh session must not hang the suite's exit ------------------------------------------------------
#
# A zenoh session with a callback subscriber that is never closed keeps a non-daemon thread, and Python joins those
# before it exits: forever (../shared/notes, A9). One test that failed before its close() so hung CI past its limit
# after printing its summary. The suite ends instead, naming the threads, with a failing status.

_status = {"exit": 0}


def pytest_sessionfinish(session, exitstatus):
    _status["exit"] = int(exitstatus)


def pytest_unconfigure(config):
    left = [t.name for t in threading.enumerate()
            if t is not threading.main_thread() and not t.daemon and t.is_alive()]
    if left:
        sys.stdout.flush()
        print(f"error: the tests left {len(left)} non-daemon threads that would hang the exit (a zenoh session not "
              f"closed?): {', '.join(left)}", file=sys.stderr, flush=True)
        os._exit(_status["exit"] or 1)
