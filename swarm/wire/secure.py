"""`swarm secure init`: what a secure deployment of one scenario needs, so that only the right processes can join
a swarm and each can do only its own part.

* A certificate authority (`ca.pem`, `ca.key`) and, signed by it, a certificate and key per process identity:
  `router`, `launcher`, `topology`, `reference`, `robot-<id>` for each robot, `observer` (the viewer). They are
  made with the `openssl` command (present wherever zenoh's TLS is used; no Python package needed), EC P-256 keys
  (quick to make, also for hundreds of robots).
* Zenoh configurations: `router.json5` (a TLS listener with mutual authentication, and the access control, which
  only the router holds) and `<identity>.json5` for every other process (its certificate, the CA, mutual TLS).
  Certificate paths in them are relative: copy the folder (or the files a host needs) as it is.

The access control lets each identity, by its certificate's common name, put, declare and query only what its
role does in this code (the namespace is part of every rule): `robot-N` puts only on `robot/N/...` and declares
only its own liveliness token; `reference` only the reference; `topology` only the topology and scenario keys;
`launcher` the start and done signals and what it collects; `observer` reads and puts nothing. Everything the
router forwards out (egress) is allowed: what a process may receive is what it may subscribe to.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from swarm.scenarios import Scenario
from swarm.wire.identity import LAUNCHER, REFERENCE, TOPOLOGY, VIEWER, ProcessId
from swarm.wire.keys import Keys

ROLES = ("router", "launcher", "topology", "reference", "observer")
MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
            "declare_liveliness_subscriber", "liveliness_query")
DEFAULT_DAYS = 365


class SecureError(RuntimeError):
    """Making the files failed (the message names the step)."""


def identities(scn: Scenario) -> list[str]:
    return [*ROLES, *(f"robot-{rid}" for rid in scn.robot_ids)]


def _may(ident: str, **kinds: list[str]) -> list[dict]:
    """Ingress rules of one identity: message kind -> key expressions."""
    return [{"id": f"{ident}-{kind}", "permission": "allow", "flows": ["ingress"], "messages": [kind],
             "key_exprs": list(keys)} for kind, keys in kinds.items()]


def access_control(scn: Scenario, namespace: str, routers: list[str] = ("router",)) -> dict:
    """The router's access_control section for this scenario's identities in `namespace`: each role's own puts,
    declarations and queries, built from the same swarm.wire.keys the processes use; `routers`, the routers of a
    mesh, may forward everything of the namespace to one another."""
    k = Keys(namespace)
    alive = {"declare_liveliness_subscriber": [k.alive_all], "liveliness_query": [k.alive_all]}
    # the launcher, and a standby (`swarm standby --secure`: it holds the launcher's identity, the one it takes over
    # as): the journal's mirror both ways, the standbys' tokens
    grants: dict[str, list[dict]] = {
        "launcher": _may("launcher",
                         put=[k.supervisor_event, k.supervisor_progress, k.robot_sample("*"),  # stand-in samples
                              k.pose_cell("*", "*"), k.moved(LAUNCHER), k.journal_live],  # and stopped robots
                         declare_queryable=[k.all_resume, k.journal_bytes], reply=[k.all_resume, k.journal_bytes],
                         declare_subscriber=[k.topology_state, k.topology_partition, k.robot_sample("*"),
                                             k.robot_report("*"), k.robot_event("*"), k.all_moved, k.all_dropped,
                                             k.journal_live],
                         query=[k.heard_of("*", "*"), k.robot_sample("*"), k.robot_report("*"),
                                k.topology_membership, k.all_plans, k.topology_set, k.journal_bytes],
                         liveliness_token=[k.alive("launcher") + "/*", k.alive("start") + "/**", k.alive("done"),
                                           k.standby("**")],
                         declare_liveliness_subscriber=[k.alive_all, k.standby("**")],
                         liveliness_query=[k.alive_all, k.standby("**")]),
        "topology": _may("topology",
                         put=[k.topology_event, k.topology_state, k.topology_membership, k.topology_partition,
                              k.topology_observed, k.moved(TOPOLOGY), k.dropped(TOPOLOGY)],
                         declare_subscriber=[k.robot_sample("*")],  # [communication]: the graph it watches
                         declare_queryable=[k.topology_keys, k.scenario], reply=[k.topology_keys, k.scenario],
                         query=[k.resume(TOPOLOGY)], liveliness_token=[k.token(TOPOLOGY)], **alive),
        "reference": _may("reference",
                          put=[k.reference_state, k.moved(REFERENCE), k.dropped(REFERENCE)],
                          declare_queryable=[k.reference_state], reply=[k.reference_state],
                          declare_subscriber=[k.robot_sample("*")], query=[k.scenario, k.resume(REFERENCE)],
                          liveliness_token=[k.token(REFERENCE)], **alive),
        "observer": _may("observer",
                         declare_subscriber=[k.robot_sample("*"), k.reference_state, k.topology_event,
                                             k.topology_membership, k.topology_partition, k.topology_observed,
                                             k.supervisor_event, k.robot_event("*")],
                         query=[k.scenario, k.topology_graph], put=[k.moved(VIEWER), k.dropped(VIEWER)],
                         liveliness_token=[k.token(VIEWER)], **alive),
    }
    for rid in scn.robot_ids:
        pid = ProcessId.robot(rid)
        grants[pid.slug] = _may(
            pid.slug,
            put=[k.robot_puts(rid), k.moved(pid), k.pose_cell("*", "*", rid)],  # its own pose on its cell ([safety])
            declare_queryable=[k.robot_state(rid), k.robot_sample(rid), k.heard_by(rid), k.robot_report(rid)],
            reply=[k.robot_keys(rid)],
            declare_subscriber=[k.robot_state("*"), k.reference_state, k.topology_membership, k.supervisor_progress,
                                k.pose_cell("*", "*")],
            query=[k.robot_state("*"), k.heard_of(rid), k.topology_plan(rid), k.scenario, k.resume(pid),
                   k.reference_state, k.topology_membership],
            liveliness_token=[k.token(pid)], **alive)
    meshed = [r for r in routers if r != "router"] if len(routers) > 1 else []
    everyone = [i for i in identities(scn) if i != "router"] + meshed + (["router"] if meshed else [])
    rules = [{"id": "egress", "permission": "allow", "flows": ["egress"], "messages": list(MESSAGES),
              "key_exprs": [k.root + "/**"]}]
    policies = [{"rules": ["egress"], "subjects": everyone}]
    if meshed:  # router to router: everything of the namespace, both ways
        rules.append({"id": "mesh", "permission": "allow", "flows": ["ingress"], "messages": list(MESSAGES),
                      "key_exprs": [k.root + "/**"]})
        policies.append({"rules": ["mesh"], "subjects": ["router", *meshed]})
    for ident, own in grants.items():
        rules += own
        policies.append({"rules": [r["id"] for r in own], "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": i, "cert_common_names": [i]} for i in everyone], "policies": policies}


def _openssl(*args: str, cwd: Path) -> None:
    r = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SecureError(f"openssl {args[0]} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")


def _write_json5(path: Path, comment: str, obj: dict) -> None:
    path.write_text(f"// {comment}\n" + json.dumps(obj, indent=2) + "\n", encoding="utf-8")


def mesh_routers(router_hosts: list[str]) -> list[str]:
    """The router identities: `router` alone, or with several router hosts (a mesh) also `router-1`, `router-2`,
    ... one per host, in the order given."""
    return [f"router-{k}" for k in range(1, len(router_hosts) + 1)] if len(router_hosts) > 1 else []


def _alt_names(hosts) -> str:
    names = ["DNS:localhost", "IP:127.0.0.1"] + [
        (f"IP:{h}" if h.replace(".", "").isdigit() or ":" in h else f"DNS:{h}") for h in hosts]
    return f"subjectAltName={','.join(dict.fromkeys(names))}\nextendedKeyUsage=serverAuth,clientAuth\n"


def _certify(ident: str, out: Path, days: int, hosts) -> None:
    """`ident`.key and `ident`.pem, signed by the CA, valid for `hosts` (and localhost) as a server."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    (out / "openssl-ext.cnf").write_text(_alt_names(hosts), encoding="utf-8")
    _openssl("req", *ec, "-keyout", f"{ident}.key", "-out", f"{ident}.csr", "-subj", f"/CN={ident}", cwd=out)
    _openssl("x509", "-req", "-in", f"{ident}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", f"{ident}.pem", "-days", str(days), "-extfile", "openssl-ext.cnf", cwd=out)
    (out / f"{ident}.csr").unlink()


def init(scn: Scenario, namespace: str, out: Path, *, router_hosts: list[str] = (), listen: str = "tls/0.0.0.0:7447",
         days: int = DEFAULT_DAYS) -> list[str]:
    """Write the CA, every identity's certificate and key, and the zenoh configurations into `out`. The router's
    certificate names `router_hosts` (and localhost, 127.0.0.1): the addresses the others connect to it by. With
    several router hosts (a mesh), each also gets its own identity, `router-K`, named by its host only, with the
    same access control, which lets the mesh's routers forward one another's traffic (each router enforces its
    own clients' rules). Returns the identities. Raises SecureError."""
    if shutil.which("openssl") is None:
        raise SecureError("the openssl command is not installed (Debian: apt-get install openssl)")
    out.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days),
             "-subj", f"/CN=swarm-{namespace}-ca", cwd=out)
    ids = identities(scn)
    meshed = mesh_routers(list(router_hosts))
    for ident in ids:
        _certify(ident, out, days, router_hosts)
    for ident, host in zip(meshed, router_hosts):
        _certify(ident, out, days, [host])
    acl = access_control(scn, namespace, routers=["router", *meshed])
    for ident in ["router", *meshed]:
        _write_json5(out / f"{ident}.json5", f"a swarm router of namespace {namespace}: swarm router --zenoh-config "
                                             f"{ident}.json5 (TLS with mutual authentication; it holds the access "
                                             f"control)",
                     {"mode": "router", "listen": {"endpoints": [listen]},
                      "transport": {"link": {"tls": {"listen_certificate": f"{ident}.pem",
                                                     "listen_private_key": f"{ident}.key",
                                                     "connect_certificate": f"{ident}.pem",
                                                     "connect_private_key": f"{ident}.key",
                                                     "root_ca_certificate": "ca.pem", "enable_mtls": True}}},
                      "access_control": acl})
    for ident in ids[1:]:
        _write_json5(out / f"{ident}.json5", f"{ident} of namespace {namespace}: --zenoh-config {ident}.json5 "
                                             f"--connect tls/ROUTER_HOST:7447",
                     {"mode": "client",
                      "transport": {"link": {"tls": {"root_ca_certificate": "ca.pem",
                                                     "connect_certificate": f"{ident}.pem",
                                                     "connect_private_key": f"{ident}.key", "enable_mtls": True}}}})
    return ids + meshed
