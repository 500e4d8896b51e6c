"""``docs/result_schema.md``: the JSON schema of ``RunResult.dds`` and of each node's
stats, generated from the dataclasses of :mod:`lyapet_ros.core.dds_report` (``python -m
lyapet_ros.report.schema_doc --write docs/result_schema.md``; a test checks it is
current). The module is ROS-free.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lyapet_ros.core.dds_report import NODE_STATS, DdsReport, schema_rows

__all__ = ["markdown"]


def markdown() -> str:
    """The schema as Markdown tables: the report, then each node's stats."""
    out = ["# The `dds` part of a lyapet report", "",
           "Generated from `lyapet_ros/core/dds_report.py` by `python -m "
           "lyapet_ros.report.schema_doc --write docs/result_schema.md`; do not edit.",
           "`RunResult.dds` (the `dds` key of every JSON report `lyapet run`, `lyapet net` "
           "and the traffic meter write) has one schema in every mode; reading a report back "
           "(`RunResult.from_json`) refuses unknown keys.", "",
           "| field | type | meaning |", "|---|---|---|"]
    out += [f"| `{n}` | {t} | {d} |" for n, t, d in schema_rows(DdsReport)]
    for name, cls in NODE_STATS.items():
        out += ["", f"## `dds.nodes[\"{name}\"]`: {cls.__name__}", "",
                "| field | type | meaning |", "|---|---|---|"]
        out += [f"| `{n}` | {t} | {d} |" for n, t, d in schema_rows(cls, "")]
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--write", metavar="FILE", help="write the schema here (default: print)")
    a = ap.parse_args()
    if a.write:
        Path(a.write).write_text(markdown())
    else:
        sys.stdout.write(markdown())
