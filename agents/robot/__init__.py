"""One robot as its own process: the agent (wiring and step loop), its pure inboxes, its plan, its step sync, its plant."""
