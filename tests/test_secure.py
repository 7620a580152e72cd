"""Only the right processes join, and each does only its own part: mutual TLS and the router's access control
made by `swarm secure init`, on loopback."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from procs import Proc, journal_step, start_router, wait_until
from test_distributed import assert_same_trajectory
from test_faults import simulate_to

from swarm.scenarios import load_scenario
from swarm.wire import messages as msg
from swarm.wire.keys import Keys
from swarm.wire.secure import access_control
from swarm.wire.transport import JoinError, free_loopback_endpoint, load_config, open_client

NS = "sec"


@pytest.fixture(scope="module")
def secure_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("secure")
    code, stdout, err = Proc("secure", "init", "--scenario", "paper-fixed", "--namespace", NS, "--out", out).finish()
    assert code == 0, err
    assert stdout.startswith(f"wrote {out}: ca.pem, router.json5 (access control for namespace {NS})")
    return out


@pytest.fixture
def tls_router(secure_dir):
    endpoint = free_loopback_endpoint("tls")
    r = start_router(endpoint, "--zenoh-config", secure_dir / "router.json5")
    try:
        yield endpoint
    finally:
        r.kill_group()
        r.finish(timeout_s=5)


def session_as(secure_dir, identity: str, endpoint: str):
    return open_client(endpoint, config_file=str(secure_dir / f"{identity}.json5"))


def test_secure_init_writes_a_ca_an_identity_each_and_the_access_control(secure_dir):
    scn = load_scenario("paper-fixed")
    for ident in ("router", "launcher", "topology", "reference", "observer", *(f"robot-{r}" for r in scn.robot_ids)):
        assert (secure_dir / f"{ident}.pem").is_file() and (secure_dir / f"{ident}.key").is_file()
        if ident != "router":
            c = load_config(str(secure_dir / f"{ident}.json5"))  # relative certificate paths, resolved here
            assert json.loads(c.get_json("transport/link/tls/connect_certificate")) == str(secure_dir / f"{ident}.pem")
    load_config(str(secure_dir / "router.json5"))  # zenoh takes it (it knows every field)
    text = (secure_dir / "router.json5").read_text()
    acl = json.loads(text[text.index("\n"):])["access_control"]  # after the comment line, plain JSON
    assert acl["default_permission"] == "deny" and acl == json.loads(json.dumps(access_control(scn, NS)))
    robot3 = [r for r in acl["rules"] if r["id"].startswith("robot-3-")]
    assert {r["id"]: r["key_exprs"] for r in robot3}["robot-3-put"] == [
        f"swarm/{NS}/robot/3/*", f"swarm/{NS}/moved/robot-3", f"swarm/{NS}/pose/*/*/3"]
    assert all(k.startswith(f"swarm/{NS}/") for r in acl["rules"] for k in r["key_exprs"])  # the namespace in each


def test_a_secure_run_equals_simulate(secure_dir, tmp_path):
    code, stdout, err = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "2", "--secure", secure_dir,
                             "--namespace", NS, "--out", tmp_path / "run", "--json").finish(timeout_s=120)
    assert code == 0, err
    assert json.loads(stdout.strip().splitlines()[-1])["endpoint"].startswith("tls/127.0.0.1:")
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 2.0), np.load(tmp_path / "run" / "trajectory.npz"))


def test_without_a_certificate_or_on_tcp_a_process_is_refused_in_one_line(secure_dir, tls_router):
    tcp = tls_router.replace("tls/", "tcp/")
    cases = ((["--connect", tls_router], tls_router), (["--connect", tcp, "--zenoh-config",
                                                         secure_dir / "robot-1.json5"], tcp))
    started = [(Proc("agent", "--robot-id", "1", "--namespace", NS, *args), endpoint) for args, endpoint in cases]
    for p, endpoint in started:  # both at once: each is refused only after its connect timeout (20 s)
        code, _, err = p.finish(timeout_s=60)
        assert code == 1, err
        assert err.strip() == (f"error: robot 1: cannot join the zenoh router at {endpoint}: it refused this process "
                               f"or could not be reached (zenoh reports both the same way: check the address, tcp/ or "
                               f"tls/ as the router listens, and this process's certificate)")
    with pytest.raises(JoinError):
        open_client(tls_router)


class Heard:
    def __init__(self, session, key: str, liveliness: bool = False):
        self.got: list[str] = []
        self.cond = threading.Condition()
        if liveliness:
            self.sub = session.liveliness().declare_subscriber(key, self._on, history=True)
        else:
            self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self.cond:
            self.got.append(str(sample.key_expr) if sample.payload is None or not sample.payload.to_bytes()
                            else sample.payload.to_bytes().decode(errors="replace"))
            self.cond.notify_all()

    def wait_for(self, item: str, timeout_s: float = 10.0) -> None:
        with self.cond:
            assert self.cond.wait_for(lambda: any(item in g for g in self.got), timeout_s), (item, self.got)


def test_each_identity_puts_and_declares_only_its_own(secure_dir, tls_router):
    """robot-3 cannot put on robot 2's keys, on the reference, or in another namespace, nor declare robot 2's
    liveliness token; the observer puts nothing. Each control (its own put, its own token) gets through, and is
    what the listener waits for: what was refused had been sent before it."""
    keys = Keys(NS)
    with session_as(secure_dir, "robot-1", tls_router) as listener, \
            session_as(secure_dir, "robot-3", tls_router) as robot3, \
            session_as(secure_dir, "robot-2", tls_router) as robot2, \
            session_as(secure_dir, "observer", tls_router) as observer:
        states = Heard(listener, keys.root + "/robot/*/state")
        reference = Heard(listener, keys.reference_state)
        tokens = Heard(listener, keys.alive_robots, liveliness=True)
        time.sleep(0.5)  # ok-sleep: declarations reach the router; the controls below prove delivery anyway
        robot3.put(keys.robot_state(2), "forged by robot-3")
        robot3.put(keys.reference_state, "forged reference")
        robot3.put(Keys("other").robot_state(3), "robot-3 in another namespace")
        observer.put(keys.robot_state(2), "put by the observer")
        forged_token = robot3.liveliness().declare_token(keys.alive("robot", 2))
        robot3.put(keys.robot_state(3), "robot-3 own")
        robot2.put(keys.robot_state(2), "robot-2 own")
        own_token = robot3.liveliness().declare_token(keys.alive("robot", 3))
        states.wait_for("robot-3 own")
        states.wait_for("robot-2 own")
        tokens.wait_for(keys.alive("robot", 3))
        assert states.got.count("forged by robot-3") == 0 and "put by the observer" not in states.got
        assert reference.got == [] and keys.alive("robot", 2) not in tokens.got
        del forged_token, own_token
        # [safety]'s pose cells: a robot puts its own pose there, not another's, and hears the others'
        cells = Heard(listener, keys.pose_cell("*", "*"))
        time.sleep(0.5)  # ok-sleep: as above
        robot3.put(keys.pose_cell(0, -1, 2), "robot-3 as robot 2 on a cell")
        robot3.put(keys.pose_cell(0, -1, 3), "robot-3 on its cell")
        cells.wait_for("robot-3 on its cell")
        assert "robot-3 as robot 2 on a cell" not in cells.got


def test_forged_states_and_reference_from_a_robot_identity_change_nothing(secure_dir, tls_router, tmp_path):
    """A process holding robot 3's identity floods well-formed robot-2 states and reference batches all through a
    secure lockstep run (on an external TLS router): the run equals swarm simulate."""
    keys = Keys(NS)
    p = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "3", "--connect", tls_router, "--secure",
             secure_dir, "--namespace", NS, "--out", tmp_path / "run", "--json")
    stop = threading.Event()

    def flood():
        with session_as(secure_dir, "robot-3", tls_router) as s:
            k = 0
            while not stop.is_set():
                s.put(keys.robot_state(2), msg.RobotState.pack(2, k % 3000, [9.0] * 4, [9.0] * 3, 9.0, [9.0] * 2))
                s.put(keys.reference_state, msg.ReferenceBatch.pack(k % 3000, [[9.0] * 3], [[9.0, 9.0]], [9.0]))
                k += 1
                time.sleep(0.001)  # ok-sleep: the flood's pace

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        p.wait_for_line("processes joined")
        flooder.start()
        code, stdout, err = p.finish(timeout_s=120)
    finally:
        stop.set()
        p.kill_group()
    flooder.join(timeout=10)
    assert code == 0, err
    assert json.loads(stdout.strip().splitlines()[-1])["dropped_messages"] == 0  # refused at the router: never seen
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 3.0), np.load(tmp_path / "run" / "trajectory.npz"))


def test_a_standby_takes_over_a_secure_run_and_equals_simulate(secure_dir, tls_router, tmp_path):
    """`swarm standby --secure DIR` joins as the launcher (the identity it takes over as): the access control lets
    it mirror the journal, and once the launcher is SIGKILLed it leads the run to its end with every process on
    its own identity; the run equals simulate. Without --secure it cannot even join the TLS router (one line)."""
    from test_standby import kill_the_launcher_once_past

    code, _, err = Proc("standby", "--connect", tls_router, "--namespace", NS, "--out", tmp_path / "plain",
                        "--wait", "1").finish(timeout_s=60)
    assert code != 0 and "cannot join the zenoh router" in err.strip().splitlines()[-1], err
    run_dir, standby_dir = tmp_path / "run", tmp_path / "standby"
    launcher = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "6", "--connect", tls_router, "--secure",
                    secure_dir, "--namespace", NS, "--out", run_dir)
    standby = Proc("standby", "--connect", tls_router, "--namespace", NS, "--out", standby_dir, "--secure",
                   secure_dir, "--json")
    code, stdout, err = kill_the_launcher_once_past(launcher, standby, run_dir, 2000)
    assert code == 0, err
    m = json.loads(stdout.strip().splitlines()[-1])
    assert m["launcher_outages"][0]["taken_over_by"].startswith("standby "), m["launcher_outages"]
    assert m["dropped_messages"] == 0
    assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 6.0), np.load(standby_dir / "trajectory.npz"))


def test_a_secure_mesh_of_two_routers_equals_simulate_through_the_death_of_one(tmp_path):
    """`swarm secure init` with two router hosts: each router its own certificate and the same access control,
    meshed with --peer over mutual TLS. The robots join router 2 first, the launcher router 1; router 2 is killed
    mid-run, the robots move to router 1 (no restart), and the run still equals simulate."""
    out = tmp_path / "secure"
    code, stdout, err = Proc("secure", "init", "--scenario", "paper-fixed", "--namespace", NS, "--out", out,
                             "--router-host", "127.0.0.1", "--router-host", "127.0.0.2").finish()
    assert code == 0 and (out / "router-1.json5").is_file() and (out / "router-2.json5").is_file(), err
    e1, e2 = free_loopback_endpoint("tls"), free_loopback_endpoint("tls")
    r1 = start_router(e1, "--zenoh-config", out / "router-1.json5")
    r2 = start_router(e2, "--zenoh-config", out / "router-2.json5", "--peer", e1)
    run_dir = tmp_path / "run"
    launcher = Proc("run", "--viewer", "none", "paper-fixed", "--duration", "3", "--secure", out, "--namespace", NS,
                    "--connect", f"{e1},{e2}", "--external-agents", "--out", run_dir, "--json")
    agents = [Proc("agent", "--robot-id", r, "--connect", e2, "--connect", e1, "--namespace", NS, "--zenoh-config",
                   out / f"robot-{r}.json5") for r in range(1, 6)]
    try:
        wait_until(lambda: journal_step(run_dir) > 1000, 90, "the run to get past step 1000")
        r2.kill_group()
        code, stdout, err = launcher.finish(timeout_s=120)
        assert code == 0, err + "".join(line for a in agents for line in a.err[-5:])
        m = json.loads(stdout.strip().splitlines()[-1])
        assert m["restarts"] == [] and sorted(x["process"] for x in m["router_moves"]) == \
            [f"robot {r}" for r in range(1, 6)], m["router_moves"]
        assert all(x["from"] == e2 and x["to"] == e1 for x in m["router_moves"]), m["router_moves"]
        assert_same_trajectory(simulate_to(tmp_path / "sim", "paper-fixed", 3.0), np.load(run_dir / "trajectory.npz"))
    finally:
        for p in (launcher, r1, r2, *agents):
            p.kill_group()



def _listening(port: int) -> set[str]:
    """The IPv4 addresses a TCP socket of this host listens on at `port` (/proc/net/tcp)."""
    import socket
    import struct
    from pathlib import Path

    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        address, hex_port = fields[1].split(":")
        if fields[3] == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
            found.add(socket.inet_ntoa(struct.pack("<I", int(address, 16))))
    return found


def test_a_secure_runs_served_viewer_listens_on_loopback_only(secure_dir, tmp_path):
    """`--viewer serve` in a --secure run: the web viewer and its gRPC server listen on 127.0.0.1 only (its
    recording would otherwise be open to the network without authentication), and the run says so in its line."""
    import os
    import signal

    from test_viewer import _free_ports

    web, grpc = _free_ports(2)
    run = Proc("run", "paper-fixed", "--duration", "1", "--secure", secure_dir, "--namespace", NS, "--viewer",
               f"serve={web}:{grpc}", "--keep-serving", "--out", tmp_path / "run")
    try:
        line = run.wait_for_line("listening on 127.0.0.1 only", timeout_s=60)
        assert line.strip() == (f"viewer: web viewer: http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/"
                                f"proxy (for as long as the run lasts; listening on 127.0.0.1 only (a --secure run's "
                                f"recording is not open to the network: --serve-bind ADDR opens it))"), line
        run.wait_for_line("(until Ctrl-C; listening on 127.0.0.1 only)", timeout_s=120)
        assert _listening(web) == {"127.0.0.1"} and _listening(grpc) == {"127.0.0.1"}
        os.killpg(run.p.pid, signal.SIGINT)
        code, _, err = run.finish(timeout_s=60)
    finally:
        run.kill_group()
    assert code == 0, err
    assert _listening(web) == set() and _listening(grpc) == set()  # its server ended with it


def test_the_observer_identity_watches_a_secure_range_limited_run(tmp_path):
    """`swarm topology watch` on the observer's identity, against a TLS router with the access control `swarm
    secure init --scenario range-limited` writes: the topology manager may hear the robots' samples and put the
    graph it observes, the observer may hear that; its lines are simulate's, and it ends with the run."""
    from test_communication import assert_watched_as_simulated

    sec, ns = tmp_path / "secure", "watched"
    code, _, err = Proc("secure", "init", "--scenario", "range-limited", "--namespace", ns, "--out", sec).finish()
    assert code == 0, err
    endpoint = free_loopback_endpoint("tls")
    router = start_router(endpoint, "--zenoh-config", sec / "router.json5")
    try:
        watch = Proc("topology", "watch", "--connect", endpoint, "--namespace", ns, "--zenoh-config",
                     sec / "observer.json5")
        code, _, err = Proc("run", "--viewer", "none", "range-limited", "--duration", "4", "--connect", endpoint,
                            "--secure", sec, "--namespace", ns, "--out", tmp_path / "run").finish(timeout_s=120)
        assert code == 0, err
        code, out, err = watch.finish(timeout_s=60)
        assert code == 0, err
    finally:
        router.kill_group()
        router.finish(timeout_s=5)
    lines = out.strip().splitlines()
    assert lines[-1].startswith("ok: the run is over (") and len(lines) >= 3, out
    scn = load_scenario("range-limited").with_duration(4.0)
    assert_watched_as_simulated(scn, lines[:-1], every=False)
