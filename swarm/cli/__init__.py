"""The command line: `entry` (the console script; light processes are dispatched before typer loads) and `app`."""
