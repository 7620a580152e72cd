"""docs/protocol.md's table of messages, made from their declarations (swarm.wire.messages, swarm.wire.outages), so
that the document and the wire cannot drift apart: `python -m swarm.wire.protocol_doc` rewrites the section between
its markers, `--check` only says whether it is current (a test runs it)."""

from __future__ import annotations

import sys
from pathlib import Path

from swarm.wire import messages, outages, report
from swarm.wire.spec import REQUIRED, Message, all_messages

BEGIN = "<!-- messages: made by `python -m swarm.wire.protocol_doc` from swarm/wire/messages.py; do not edit -->"
END = "<!-- end of messages -->"
DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _default(default) -> str:
    if default is REQUIRED:
        return "required"
    return "absent: `null`" if default is None else f"absent: `{default!r}`".replace("True", "true").replace(
        "False", "false")


def describe(cls: type[Message]) -> str:
    """One message: its tag, its meaning, and a row per field (key, type, when absent, meaning)."""
    summary = " ".join((cls.__doc__ or "").split("\n\n")[0].split())
    rows = [f"| `{f.key}` | {_cell(f.type.doc)} | {_default(f.default)}{', left out when null' if f.omit_none else ''}"
            f" | {_cell(f.doc)} |" for f in cls.spec.fields]
    return "\n".join([f"### `{cls.TAG}`: {cls.__name__}", "", summary, "", "| key | type | | meaning |",
                      "|---|---|---|---|", *rows])


def section() -> str:
    """The generated section, markers included."""
    parts = [describe(cls) for module in (messages, report, outages) for cls in all_messages(module)]
    return "\n\n".join([BEGIN, *parts, END])


def rewritten(text: str) -> str:
    """`text` (docs/protocol.md) with its generated section made current."""
    head, sep, rest = text.partition(BEGIN)
    if not sep or END not in rest:
        raise ValueError(f"{DOC}: no section between {BEGIN!r} and {END!r}")
    return head + section() + rest.partition(END)[2]


def main(argv: list[str]) -> int:
    text = DOC.read_text(encoding="utf-8")
    new = rewritten(text)
    if "--check" in argv:
        if new != text:
            print(f"error: {DOC}: its table of messages is not that of swarm/wire/messages.py; run "
                  f"python -m swarm.wire.protocol_doc", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
