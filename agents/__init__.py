"""The process layer: every process of a distributed run (robots, reference, topology manager, viewer, launcher).

`runtime` is the skeleton they all run; `robot`, `launcher`, `supervision` and `viewer` are the roles and the
launcher's parts; `topology_manager` and `reference_publisher` are the two service processes. Everything here
calls the pure core in `swarm` and speaks the wire of `swarm.wire`.
"""
