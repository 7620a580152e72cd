"""`swarm standby`: a launcher in waiting on another host, that takes the run over by itself when its launcher is
gone (agents/launcher/standby.py), then completes it as `swarm run --resume` would, from its own mirror."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Optional

import typer

from agents.defaults import MOVE_GRACE_S, STANDBY_GRACE_S, STANDBY_RUN_WAIT_S
from swarm.cli.common import JsonOpt, endpoints_option, fail, namespace_option, note


def standby(
    connect: Annotated[list[str], typer.Option("--connect", help="The routers the run's processes join (EP1,EP2 "
                                               "or repeated: in order of preference).", show_default=False)],
    namespace: Annotated[str, typer.Option("--namespace", help="The run's key namespace.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", help="The folder its mirror of the run folder's journal goes into "
                                      "(new, empty, or this run's mirror); the run's folder once it takes over.",
                                      show_default=False)],
    grace: Annotated[float, typer.Option("--grace", min=0.0, help="Seconds beyond the move grace (1.5 s) without "
                                         "a launcher before it takes over.")] = STANDBY_GRACE_S,
    wait: Annotated[float, typer.Option("--wait", min=0.0, help="Seconds it waits for the run's launcher (a "
                                        "standby may be started first).")] = STANDBY_RUN_WAIT_S,
    zenoh_config: Annotated[Optional[str], typer.Option("--zenoh-config", help="A zenoh configuration file for "
                                                        "its session.", show_default=False)] = None,
    secure: Annotated[Optional[Path], typer.Option("--secure", help="A `swarm secure init` folder (a copy of the "
                                                   "run's): it joins as the launcher, the identity it takes over "
                                                   "as, and starts processes with their own.",
                                                   show_default=False)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Stand by for a run's launcher: mirror its journal live, and take the run over by itself (as `swarm run
    --resume` does) once the launcher has been gone the move grace plus --grace; the oldest of several standbys
    takes over, the others go on standing by for the new launcher."""
    from agents.launcher.durable import resumed_run
    from agents.launcher.journal import JournalError
    from agents.launcher.standby import Standby, StandbyError, check_folder
    from agents.runtime.process import install_signal_handlers
    from swarm.cli.run import _launch
    from swarm.wire.keys import Keys
    from swarm.wire.transport import JoinError, open_client

    endpoints = endpoints_option(connect, "--connect")
    keys = Keys(namespace_option(namespace))
    if secure is not None:
        if zenoh_config is not None:
            raise fail("--zenoh-config: cannot be given with --secure (the folder's launcher.json5 is the "
                       "standby's configuration)")
        if not (secure / "launcher.json5").is_file():
            raise fail(f"--secure: {secure}: no launcher.json5 there (make the folder with swarm secure init)")
        zenoh_config = str(secure / "launcher.json5")
    try:
        check_folder(out, namespace)
    except StandbyError as exc:
        raise fail(str(exc)) from None
    install_signal_handlers()
    try:
        session = open_client(endpoints, config_file=zenoh_config)
    except JoinError as exc:
        raise fail(f"--connect: {exc}") from None
    # the session stays open through a takeover, its declarations undeclared: the routers keep this host's link
    # while the launcher joins them (a new session's join just after this one's close failed, now and then, on a
    # router still busy with the cut-off launcher's links)
    with session:
        sb = Standby(session, keys, out, grace_s=grace, wait_s=wait, say=lambda line: note("standby", line))
        try:
            takeover = sb.run()
        except StandbyError as exc:
            raise fail(str(exc)) from None
        except KeyboardInterrupt:
            raise fail("interrupted (the run goes on without this standby)", 130) from None
        finally:
            sb.close()
        if takeover is None:
            note("standby", f"the run finished under its launcher; its journal's mirror is in {out}")
            return
        try:  # the launcher joins the standby's routers (the run's own router went with the launcher's host)
            config, restored = resumed_run(out, endpoints, own_router=False)
        except JournalError as exc:
            raise fail(f"standby: cannot take over: {exc}") from None
        if (config.secure is None) != (secure is None):
            raise fail(f"standby: cannot take over: the run was started {'with' if config.secure else 'without'} "
                       f"--secure, and this standby {'without' if secure is None else 'with'} it")
        if secure is not None:  # this host's copy of the run's identities
            config = dataclasses.replace(config, secure=secure)
        note("standby", f"the launcher has been gone {grace + MOVE_GRACE_S:g} s: taking the run over from {out}")
        restored.takeover = takeover
        _launch(config, as_json, resumed=restored)
