"""The `swarm` console script. The swarm-side processes (`agent`, `reference`, `topology` without `set` or `watch`,
`viewer`, `ros2-sim`, `router`) are
dispatched before typer is imported, to keep them light (see swarm.cli.processes); everything else is the typer
app in swarm.cli.app. A usage error of the typer app (an unknown option, a value out of range) ends, like every other
bad input, with one line `error: ...` and exit code 2, not typer's framed panel."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    typer_topology = argv[:1] == ["topology"] and argv[1:2] in (["set"], ["watch"])  # the typer app's subcommands
    if argv and argv[0] in ("agent", "reference", "topology", "viewer", "ros2-sim", "router") and not typer_topology:
        from swarm.cli.processes import LIGHT_COMMANDS

        sys.exit(LIGHT_COMMANDS[argv[0]](argv[1:]))
    if argv[:2] == ["sweep", "show"]:  # a sweep's row, not a scenario named "show"
        argv = ["sweep-show", *argv[2:]]
    from swarm.cli.app import app

    try:
        from typer._click.exceptions import ClickException, NoArgsIsHelpError  # typer >= 0.29 vendors click
    except ImportError:  # pragma: no cover - an older typer on plain click
        from click.exceptions import ClickException, NoArgsIsHelpError

    try:
        code = app(args=argv, prog_name="swarm", standalone_mode=False)
    except NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except ClickException as exc:
        print(f"error: {exc.format_message().replace('Value error, ', '')}", file=sys.stderr)
        sys.exit(exc.exit_code)
    sys.exit(code or 0)


if __name__ == "__main__":
    main()
