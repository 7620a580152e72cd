"""Supervision: children started, watched and restarted; the robots' checkpoints; injected faults."""
