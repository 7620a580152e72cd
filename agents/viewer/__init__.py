"""The viewer: the recording (a pure function of the run's data, used by swarm simulate too) and the live observer."""
