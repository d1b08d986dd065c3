"""Copy a study report's "Beside the paper" and "Every seed" tables into docs/results.md.

    python benchmarks/results_tables.py docs/results/best/tables.md docs/results.md --study best

``uavrl report`` writes the tables (from MLflow alone); docs/results.md carries them
between ``<!-- BEGIN STUDY-paper -->`` / ``<!-- END STUDY-paper -->`` and
``<!-- BEGIN STUDY-seeds -->`` / ``<!-- END STUDY-seeds -->`` markers, so its numbers
are always the report's, never typed by hand.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

SECTIONS = {"paper": "### Beside the paper", "seeds": "### Every seed"}


def first_table(text: str, heading: str, source: Path) -> str:
    """The first Markdown table after ``heading`` in ``text``."""
    at = text.find(heading)
    if at < 0:
        raise SystemExit(f"{source}: no section {heading!r} (was it written by uavrl report?)")
    lines = text[at:].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return "\n".join(lines[start:end])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tables", type=Path, help="the report's tables.md")
    ap.add_argument("results", type=Path, help="the Markdown file with the markers (docs/results.md)")
    ap.add_argument("--study", default="best", help="the markers' name")
    args = ap.parse_args()
    text, doc = args.tables.read_text(), args.results.read_text()
    for key, heading in SECTIONS.items():
        begin, end = f"<!-- BEGIN {args.study}-{key} -->", f"<!-- END {args.study}-{key} -->"
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
        if not pattern.search(doc):
            raise SystemExit(f"{args.results}: no {begin} ... {end} markers")
        doc = pattern.sub(lambda _m, b=begin, e=end, k=heading: f"{b}\n{first_table(text, k, args.tables)}\n{e}", doc)
    tmp = args.results.with_name(f".{args.results.name}.tmp")
    tmp.write_text(doc)
    tmp.replace(args.results)
    print(f"wrote {args.results}: the {', '.join(SECTIONS.values())} tables of {args.tables}")


if __name__ == "__main__":
    main()
