"""Write docs/training.md's recipe key table from the recipe's dataclasses and
:mod:`uavrl.config.key_docs` (between its ``<!-- BEGIN recipe-keys -->`` markers).

    python scripts/key_table.py            # rewrite the table
    python scripts/key_table.py --check    # exit 1 if docs/training.md differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavrl.config.key_docs import key_table, undocumented_keys

DOC = Path(__file__).resolve().parent.parent / "docs" / "training.md"
BEGIN, END = "<!-- BEGIN recipe-keys -->", "<!-- END recipe-keys -->"


def with_table(text: str) -> str:
    """``text`` (docs/training.md) with today's table between the markers."""
    head, _, rest = text.partition(BEGIN)
    _, _, tail = rest.partition(END)
    if not rest or not tail and END not in rest:
        raise SystemExit(f"{DOC}: the markers {BEGIN} ... {END} are missing")
    return f"{head}{BEGIN}\n{key_table()}{END}{tail}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only say whether the table is today's")
    args = ap.parse_args()
    missing = undocumented_keys()
    if missing:
        print(f"uavrl/config/key_docs.py: no row for {missing}", file=sys.stderr)
        return 1
    text = DOC.read_text()
    new = with_table(text)
    if args.check:
        if new != text:
            print(f"{DOC}: the key table is not today's; run python scripts/key_table.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
