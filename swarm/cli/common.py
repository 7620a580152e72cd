"""What the `swarm` commands share: the one-line failure, notices, the checked scenario, the progress line, the
run's summary and output folder, the options used by several commands and their checks."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer

from agents.kinds import Mode
from swarm.scenarios import Scenario, ScenarioError, load_scenario, reference_warnings

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1

def fail(message: str, code: int = EXIT_BAD_INPUT) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def note(kind: str, message: str) -> None:
    typer.echo(f"{kind}: {message}", err=True)


def load_checked(spec: str, duration: float | None = None) -> Scenario:
    """Load and validate; print notices and warnings on stderr. Raises typer.Exit(2) on a bad scenario."""
    try:
        scn = load_scenario(spec).with_duration(duration)
        warnings = reference_warnings(scn)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    for n in scn.notices:
        note("notice", n)
    for w in warnings:
        note("warning", w)
    return scn


class Progress:
    """A progress bar on stderr, shown only on a terminal and only once a run has taken more than a moment."""

    def __init__(self, total: int, label: str, delay_s: float = 0.7):
        self.total, self.label, self.delay_s = total, label, delay_s
        self.started = time.monotonic()
        self.bar = None
        self.done = 0
        self.enabled = sys.stderr.isatty()

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        if self.bar is None:
            if time.monotonic() - self.started < self.delay_s or done >= self.total:
                return
            self.bar = typer.progressbar(length=self.total, label=self.label, file=sys.stderr)
            self.bar.__enter__()
        self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


def _fmt_time(t: float | None) -> str:
    return "never" if t is None else f"{t:.2f} s"


def communication_line(c: dict) -> str:
    """The summary's line of a range-limited graph: how it changed, its least lambda2, and a split said plainly."""
    lam = "lambda2 not computed (too many robots)" if c["min_lambda2"] is None else \
        f"least lambda2 {c['min_lambda2']:.3g} at {c['min_lambda2_t']:.2f} s"
    line = (f"  communication: range {c['range']:g} m{', maintained' if c['maintain'] else ''}; "
            f"{c['edges_added']} edges added, {c['edges_removed']} removed ({c['min_edges']}-{c['max_edges']} at "
            f"a time); {lam}")
    if c["disconnected_steps"]:
        line += (f"\n  communication: the graph SPLIT: disconnected at {c['disconnected_steps']} of "
                 f"{c['recorded_steps']} recorded steps (robots cut off from the informed ones lose the reference)")
    if c.get("infeasible_steps"):
        line += f"\n  communication: {c['infeasible_steps']} robot-steps without a command that keeps the edges"
    return line


def summary_table(metrics: dict) -> str:
    """The short human-readable summary of a run."""
    m = metrics
    head = (
        f"{m['scenario']} [{m['mode']}]: {m['robots']} robots, {m['steps']} steps of {m['dt'] * 1000:g} ms "
        f"({m['duration']:g} s simulated) in {m['wall_seconds']:.2f} s wall"
    )
    if m.get("pace") is not None:  # realtime
        head += f", pace {m['pace']:.3f} of real time (slowest robot), {m['late_fraction']:.0%} of steps late"
    elif m.get("robot_steps_per_second"):
        head += f", {m['steps_per_second']:,.0f} steps/s, {m['robot_steps_per_second']:,.0f} robot-steps/s"
    from swarm.metrics import SETTLING_THRESHOLDS

    rows = [head, f"  {'error':<10}{'final':>12}  {'settles (within)':>24}"]
    units = {"centroid": "m", "heading": "rad", "formation": "m"}
    bands = m.get("residual_band", {})
    for key, unit in units.items():
        final = m["final"][f"{key}_error"]
        settle = f"{_fmt_time(m['settling_time'][key])} ({SETTLING_THRESHOLDS[key]:g} {unit})"
        band = bands.get(key)
        extra = f"; stays within {band['band']:.3g} {unit} from {band['from_s']:.1f} s" if band else ""
        rows.append(f"  {key:<10}{final:>10.4g} {unit:<3}{settle:>22}{extra}")
    if bands:
        rows.append("  (a band above the tolerance is the exact sign's limit cycle, first order in dt: "
                    "docs/equations.md, 'what is left at the end')")
    rho = m.get("rho")
    if rho is not None:
        r1 = [v[0] for v in rho["final"].values()]
        r2 = [v[1] for v in rho["final"].values()]
        rows.append(f"  rho (adaptive): at the end rho1 {min(r1):.3g}-{max(r1):.3g}, rho2 {min(r2):.3g}-{max(r2):.3g} "
                    f"(largest {max(v[1] for v in rho['max'].values()):.3g})")
    safe = m.get("safety")
    if safe is not None:
        if safe["min_distance"] is None:
            rows.append(f"  safety: no two robots came within sensing range ({safe['sensing_range']:g} m)")
        else:
            a, b = safe["min_distance_pair"]
            acting = sum(safe["filter_active_steps"].values())
            rows.append(f"  safety: least distance {safe['min_distance']:.4g} m (robots {a} and {b} at "
                        f"{safe['min_distance_time']:.2f} s; radius {safe['radius']:g} m), filter acting in "
                        f"{acting} robot-steps, {safe['infeasible_steps']} without a safe command")
        if safe.get("sensing_misses"):
            rows.append(f"  safety: {safe['sensing_misses']} robots first heard within sensing range (late)")
    comm = m.get("communication")
    if comm is not None:
        rows.append(communication_line(comm))
    if m.get("diverged_at_s") is not None:
        rows.append(f"  diverged: the state left the floating-point range by t = {m['diverged_at_s']:g} s (the errors "
                    f"after it are NaN)")
    net = m.get("network")
    if net is not None:
        rows.append(network_line(net))
    for r in m.get("restarts", []):
        if r["new_pid"] is None:
            rows.append(f"  failed: {r['process']} (pid {r['pid']}) {r['cause']} at step {r['at_step']}, not restarted")
            continue
        resumed = "not resumed" if r["resumed_after_s"] is None else f"resumed after {r['resumed_after_s']:.2f} s"
        was = "one that went on through a resume" if r["pid"] is None else r["pid"]
        rows.append(f"  restart: {r['process']} (pid {was} -> {r['new_pid']}) {r['cause']} at step "
                    f"{r['at_step']}, detected after {r['detected_after_s']:.2f} s, {resumed}")
    for r in m.get("recoveries", []):
        rows.append(f"  recovery: {r['process']} frozen from {r['frozen_from_s']:.2f} s, back at the wall clock at "
                    f"{r['rejoined_at_s']:.2f} s ({r['steps_behind']} steps skipped)")
    for c in m.get("membership", []):
        edges = f" (edges {', '.join(f'{a}-{b}' for a, b in c['edges_added'])})" if c["edges_added"] else ""
        rows.append(f"  team: robot {c['robot']} {c['change']} at step {c['step']}{edges}")
    return "\n".join(rows)


def emit(metrics: dict, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(metrics))
    else:
        typer.echo(summary_table(metrics))


def write_out(out: Path, scn: Scenario, traj, metrics: dict) -> None:
    from swarm.artifacts import write_run_folder

    try:
        write_run_folder(out, scn, traj, metrics)
    except OSError as exc:
        raise fail(f"--out: cannot write the run folder {str(out)!r}: {exc.strerror or exc}") from None


ScenarioArg = Annotated[str, typer.Argument(help="A built-in scenario name (see `swarm scenario list`) or a TOML file.")]
DurationOpt = Annotated[
    Optional[float], typer.Option("--duration", help="Override the scenario's duration [s].", show_default=False)
]
OutOpt = Annotated[
    Optional[Path],
    typer.Option("--out", help="Write metrics.json, scenario.toml and trajectory.npz into this folder.", file_okay=False),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the metrics as one JSON object on the last line.")]
ViewerOpt = Annotated[Optional[str], typer.Option("--viewer", help="spawn (desktop viewer), connect[=URL] (a running "
                                                  "viewer), serve[=WEB_PORT:GRPC_PORT] (web viewer, default "
                                                  "9090:9876), save (recording.rrd in the run folder), none. "
                                                  "Default: spawn with a display, else save.",
                                                  show_default=False)]
KeepServingOpt = Annotated[bool, typer.Option("--keep-serving", help="With --viewer serve: go on serving the "
                                              "finished run to the web viewer until Ctrl-C.")]


def parse_viewer(value: str | None, run_dir: Path) -> tuple[str, str | None] | None:
    """--viewer MODE -> (sink, target) or None."""
    import os

    if value is None:
        value = "spawn" if (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) else "save"
    mode, _, arg = value.partition("=")
    if mode == "none" and not arg:
        return None
    if mode == "save" and not arg:
        return "save", str(run_dir / "recording.rrd")
    if mode == "spawn" and not arg:
        return mode, None
    if mode == "serve":
        from swarm.cli.processes import serve_ports

        try:
            return "serve", "%d:%d" % serve_ports(arg)
        except ValueError as exc:
            raise fail(f"--viewer: serve: {exc}") from None
    if mode == "connect":
        return "connect", arg or None
    raise fail(f"--viewer: {value!r} is not a viewer mode (spawn, connect[=URL], serve[=WEB_PORT:GRPC_PORT], save, "
               "none)")


def check_keep_serving(keep_serving: bool, sink) -> None:
    if keep_serving and (sink is None or sink[0] != "serve"):
        raise fail("--keep-serving: needs --viewer serve (it keeps the web viewer's data after the run)")


SECURE_BIND = "127.0.0.1"  # a --secure run's served viewer, unless --serve-bind says otherwise


def serve_bind_of(bind: str | None, sink, secure) -> tuple[str | None, str]:
    """--serve-bind ADDR checked -> (the address the served viewer listens on, None for every interface; why, for
    its line). A --secure run's viewer listens on loopback only unless an address is given: its recording would
    otherwise be open to the network without authentication."""
    import ipaddress

    if bind is not None:
        if sink is None or sink[0] != "serve":
            raise fail("--serve-bind: needs --viewer serve (it is the address the web viewer listens on)")
        try:
            ipaddress.ip_address(bind)
        except ValueError:
            raise fail(f"--serve-bind: {bind!r} is not an IP address of this host (e.g. 127.0.0.1, or 0.0.0.0 for "
                       f"every interface)") from None
        return (None if bind in ("0.0.0.0", "::") else bind), ""
    if secure is not None and sink is not None and sink[0] == "serve":
        return SECURE_BIND, " (a --secure run's recording is not open to the network: --serve-bind ADDR opens it)"
    return None, ""


def run_folder(out: Path | None, scn: Scenario, kind: str = "") -> Path:
    """--out, or runs/<timestamp>-<kind><scenario>/ (git-ignored; `kind` e.g. "sweep-")."""
    from swarm.api import default_folder

    return out if out is not None else default_folder(scn, kind)


ModeOpt = Annotated[Mode, typer.Option("--mode", help="lockstep: deterministic, equal to `swarm simulate`; "
                                       "realtime: each robot at the wall-clock rate 1/dt.", case_sensitive=False)]
ConnectOpt = Annotated[Optional[list[str]], typer.Option("--connect", help="Zenoh router endpoint, e.g. "
                                                        "tcp/192.168.1.10:7447; several, in order of preference, "
                                                        "separated by commas or repeated (a process moves to the "
                                                        "next when its router goes).", show_default=False)]
NamespaceOpt = Annotated[str, typer.Option("--namespace", help="The run's key namespace: swarm/<namespace>/...")]
ZenohConfigOpt = Annotated[Optional[str], typer.Option("--zenoh-config", help="A zenoh configuration file "
                                                       "(JSON5, as zenohd reads); --connect/--listen replace its "
                                                       "endpoints.", show_default=False)]
StepTimeoutOpt = Annotated[float, typer.Option("--step-timeout", min=0.1, help="End the run, naming what is "
                                               "missing, when a robot or the router has been missing this long [s] "
                                               "(a process waiting for another gives up after twice that).")]


def endpoint_option(value: str, option: str) -> str:
    from argparse import ArgumentTypeError

    from swarm.cli.processes import endpoint

    try:
        return endpoint(value)
    except ArgumentTypeError as exc:
        raise fail(f"{option}: {exc}") from None


def endpoints_option(values: list[str] | None, option: str, default: str | None = None) -> str | None:
    """Repeated and comma-separated endpoints -> one `EP1,EP2,...` (routers in order of preference), each checked;
    `default` when none is given."""
    from argparse import ArgumentTypeError

    from swarm.cli.processes import endpoints

    if not values:
        return default
    try:
        return ",".join(endpoints(v) for v in values)
    except ArgumentTypeError as exc:
        raise fail(f"{option}: {exc}") from None


def namespace_option(value: str) -> str:
    from swarm.wire.keys import check_namespace

    try:
        return check_namespace(value)
    except ValueError as exc:
        raise fail(str(exc)) from None


def network_line(net: dict) -> str:
    """The summary's line of metrics' `network`: the model's (missed counted), or a realtime run's (its trigger's
    figures; what the wire lost is not known)."""
    total = {k: sum(v[k] or 0 for v in net.values()) for k in ("sent", "suppressed", "received", "missed")}
    offered = total["sent"] + total["suppressed"]
    sent = f"{total['sent']} of {offered} messages sent ({total['suppressed']} held back by the trigger)"
    if any(v["missed"] is None for v in net.values()):
        return f"  network (trigger): {sent}, {total['received']} received"
    arrived = total["received"] + total["missed"]
    return f"  network (model): {sent}, {total['missed']} of {arrived} deliveries lost"
