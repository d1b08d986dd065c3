"""Shared by the benchmarks: machine description and writing a section of docs/benchmarks.md."""

from __future__ import annotations

import os
import platform
import re
import shlex
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import torch

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
HEADER = """# Benchmarks

Every number here was written by a script under `benchmarks/`; each section names
the command that produced it and the machine it ran on. Ratios are measured side
by side in one run (this machine is shared and noisy), so compare ratios, not
absolute numbers across sections.
"""


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "uavrl", "benchmarks"],
                                 capture_output=True, text=True, check=False).stdout.strip()
        if commit and changed:
            commit += " with uncommitted changes"
    except OSError:
        commit = "unknown"
    return (
        f"{cpu}; {os.cpu_count()} cores visible, torch threads {torch.get_num_threads()}; "
        f"Python {platform.python_version()}, torch {torch.__version__}; commit {commit or 'unknown'}; "
        f"{datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}"
    )


def write_section(name: str, body: str) -> None:
    """Replace (or append) the section ``name`` of docs/benchmarks.md."""
    command = "python " + shlex.join([f"benchmarks/{Path(sys.argv[0]).name}", *sys.argv[1:]])  # rerunnable as shown
    block = f"<!-- BEGIN {name} -->\n{body.rstrip()}\n\nCommand: `{command}`  \nMachine: {machine()}\n<!-- END {name} -->"
    text = DOC.read_text() if DOC.exists() else HEADER
    pattern = re.compile(rf"<!-- BEGIN {re.escape(name)} -->.*?<!-- END {re.escape(name)} -->", re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    DOC.parent.mkdir(parents=True, exist_ok=True)
    tmp = DOC.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(DOC)


def publish(name: str, text: str, write: bool = True) -> None:
    """Print a benchmark's section, and (``write``) put it into docs/benchmarks.md."""
    print(text)
    if write:
        write_section(name, text)
