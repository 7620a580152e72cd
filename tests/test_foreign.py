"""A run that shares its router with a foreign process (tests/foreign.py): malformed versions of every message
on every key, malformed queries, and malformed replies to every query the run asks, from before the run starts to
its end. The run must count and drop all of it and be exactly `swarm simulate`: no restart, no traceback."""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from procs import ENV, Proc

from swarm.scenarios import load_scenario

pytestmark = pytest.mark.processes
FOREIGN = Path(__file__).with_name("foreign.py")


def test_a_run_shrugs_off_a_foreign_process_that_sends_only_malformed_messages(tmp_path, router):
    ns = f"t{secrets.token_hex(4)}"
    ids = [str(r) for r in load_scenario("paper-fixed").robot_ids]
    foreign = subprocess.Popen([sys.executable, str(FOREIGN), router, ns, *ids], stderr=subprocess.PIPE, text=True,
                               env=ENV, start_new_session=True)
    try:
        assert "foreign: ready" in foreign.stderr.readline()  # it answers and puts before the run's processes start
        run = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "4", "--connect", router, "--namespace",
                   ns, "--out", tmp_path / "run", "--json")
        try:
            code, stdout, err = run.finish(timeout_s=120)
        finally:
            run.kill_group()
        assert foreign.poll() is None, "the foreign process ended before the run did"
    finally:
        foreign.kill()
        foreign.wait(timeout=10)
    assert code == 0, err
    assert "Traceback" not in err
    logs = {p.name: p.read_text(errors="replace") for p in (tmp_path / "run" / "logs").iterdir() if p.is_file()}
    assert logs and not [name for name, text in logs.items() if "Traceback" in text or "error:" in text]
    m = json.loads(stdout.strip().splitlines()[-1])
    assert m["restarts"] == []
    by = m["dropped_by_process"]
    # every kind of process counted what it dropped, and the total is theirs
    assert {f"robot {i}" for i in ids} | {"launcher", "reference", "topology"} <= set(by), by
    assert m["dropped_messages"] == sum(by.values()) and min(by.values()) > 10
    sim = Proc("simulate", "paper-fixed", "--duration", "4", "--out", tmp_path / "sim")
    assert sim.finish()[0] == 0
    a, b = np.load(tmp_path / "sim" / "trajectory.npz"), np.load(tmp_path / "run" / "trajectory.npz")
    for key in ("t", "x", "y", "theta", "ref"):
        assert np.array_equal(a[key], b[key]), key  # bit for bit
