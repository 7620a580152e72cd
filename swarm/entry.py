"""The `swarm` console script. The swarm-side processes (`agent`, `reference`, `topology` without `set`, `viewer`) are
dispatched before typer is imported, to keep them light (see agents.process_cli); everything else is the typer
app in swarm.cli."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("agent", "reference", "topology", "viewer") and not (argv[0] == "topology" and "set" in argv[1:2]):
        from agents.process_cli import LIGHT_COMMANDS

        sys.exit(LIGHT_COMMANDS[argv[0]](argv[1:]))
    from swarm.cli import app

    app(args=argv, prog_name="swarm")


if __name__ == "__main__":
    main()
