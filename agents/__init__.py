"""Robot, reference and topology processes (filled in by the distributed-swarm work)."""
