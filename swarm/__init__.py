"""swarm: distributed formation control of wheeled mobile robots (Dong, Ben Ghalia, Farrell).

Layers: `swarm.law`, `swarm.graph`, `swarm.reference`, `swarm.scenarios`, `swarm.simulator` and `swarm.metrics` are
the numeric core (numpy and the standard library only); the command line (`swarm.cli.app`, typer), the wire protocol
and the robot processes (zenoh) and the viewer (rerun) sit at the edges and import the core, never the reverse.
"""

__version__ = "0.1.0"
