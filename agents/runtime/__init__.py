"""What every swarm process runs: the skeleton and presence, the waits written once, the light command line, the fork server."""
