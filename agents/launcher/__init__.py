"""`swarm run`: the orchestration of one run, what it collects, what it answers, how it handles failures."""
