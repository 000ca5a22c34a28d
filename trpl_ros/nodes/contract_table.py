"""The topic contract as a markdown table, generated from ``msg_schemas/*.yaml``.

    python -m trpl_ros.nodes.contract_table [--schema-dir DIR] > topics.md

The README's topic table is this output, so the documentation cannot drift from the schemas
the nodes and tests read.
"""

from __future__ import annotations

import argparse
import sys

from trpl_ros.nodes.contract import Endpoint, load_contract

_HEADER = ("| name | kind | type | QoS | rate | from | to | what |\n"
           "|---|---|---|---|---|---|---|---|")


def _qos(ep: Endpoint) -> str:
    if ep.kind == "service":
        return ""
    q = ep.qos
    return f"{q.reliability}, {q.durability}, {q.history} {q.depth}"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_table(schema_dir: str | None = None) -> str:
    """Markdown table of every endpoint (topics first, then services, each by name).

    ``from`` / ``to`` are the publishers / subscribers of a topic, the server / clients of a
    service; ``what`` is the schema file's leading comment.
    """
    endpoints = sorted(load_contract(schema_dir).values(), key=lambda e: (e.kind != "topic", e.name))
    rows = [_HEADER]
    for ep in endpoints:
        rows.append("| " + " | ".join(_cell(c) for c in (
            f"`{ep.name}`", ep.kind, f"`{ep.type}`", _qos(ep), ep.rate, ", ".join(ep.publishers),
            ", ".join(ep.subscribers), ep.summary)) + " |")
    return "\n".join(rows) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="contract_table", description=__doc__.split("\n\n")[0])
    ap.add_argument("--schema-dir", help="folder of *.yaml schemas (default: the repository's msg_schemas/)")
    args = ap.parse_args(argv)
    try:
        sys.stdout.write(render_table(args.schema_dir))
    except ValueError as err:
        print(f"contract_table: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
