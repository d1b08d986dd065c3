"""Copy a study report's tables into docs/results.md, between markers.

    python scripts/results_tables.py docs/results/best/tables.md docs/results.md --study best

``uavrl report`` writes the tables (from MLflow alone, e.g. on the saved store
``studies/store``); docs/results.md carries them between ``<!-- BEGIN <study>-<key> -->``
and ``<!-- END <study>-<key> -->`` markers, ``key`` one of :data:`SECTIONS`, so its
numbers are always the report's, never typed by hand. tests/test_docs.py fails when a
block differs from what this writes.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

#: Marker key: the report's heading whose first table goes between the markers.
SECTIONS = {"paper": "### Beside the paper", "seeds": "### Every seed", "generalisation": "### Generalisation",
            "selection": "### The selection family", "cost": "### Cost"}


def first_table(text: str, heading: str, source: Path) -> str:
    """The first Markdown table after ``heading`` in ``text``."""
    at = text.find(heading)
    if at < 0:
        raise SystemExit(f"{source}: no section {heading!r} (was it written by uavrl report?)")
    lines = text[at:].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(lines[start:end])


def fill(doc: str, tables: str, study: str, source: Path) -> tuple[str, list[str]]:
    """``doc`` with every ``<study>-<key>`` block filled from ``tables``; the keys filled."""
    done = []
    for key, heading in SECTIONS.items():
        begin, end = f"<!-- BEGIN {study}-{key} -->", f"<!-- END {study}-{key} -->"
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
        if pattern.search(doc):
            doc = pattern.sub(lambda _m, b=begin, e=end, k=heading: f"{b}\n{first_table(tables, k, source)}\n{e}", doc)
            done.append(key)
    return doc, done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tables", type=Path, help="the report's tables.md")
    ap.add_argument("results", type=Path, help="the Markdown file with the markers (docs/results.md)")
    ap.add_argument("--study", default="best", help="the markers' name")
    args = ap.parse_args()
    doc, done = fill(args.results.read_text(), args.tables.read_text(), args.study, args.tables)
    if not done:
        raise SystemExit(f"{args.results}: no <!-- BEGIN {args.study}-<key> --> markers (keys: {', '.join(SECTIONS)})")
    tmp = args.results.with_name(f".{args.results.name}.tmp")
    tmp.write_text(doc)
    tmp.replace(args.results)
    print(f"wrote {args.results}: {', '.join(done)} of {args.tables}")


if __name__ == "__main__":
    main()
