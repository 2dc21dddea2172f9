"""Benchmark blocks in docs/benchmarks.md, written by the benchmarks themselves.

Each block is stamped with the command, the commit (``+dirty`` when the tree has
uncommitted changes), the date and the machine, and replaces the block of the
same name, so the file always holds the last run of each benchmark.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import io
import os
import platform
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
HEAD = "# Benchmarks\n\nEach block is the last run of its command, written by the command itself (`bench/record.py`).\n"


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=DOC.parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def stamp() -> str:
    commit = _git("rev-parse", "--short=12", "HEAD") or "unknown"
    if _git(
        "status", "--porcelain", "--untracked-files=no", "--", ":(top)", ":(top,exclude)docs/benchmarks.md"
    ):  # blocks aside
        commit += "+dirty"
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    return f"commit `{commit}`, {when}, {machine}"


def record(name: str, text: str, command: str | None = None) -> None:
    """Put ``text`` (what the benchmark printed) under ``## name`` in docs/benchmarks.md."""
    command = command or "python " + " ".join(sys.argv)
    block = f"## {name}\n\n`{command}`: {stamp()}\n\n```\n{text.rstrip()}\n```\n"
    doc = DOC.read_text() if DOC.exists() else HEAD
    pattern = re.compile(rf"^## {re.escape(name)}\n.*?(?=^## |\Z)", re.S | re.M)
    doc = pattern.sub(lambda _: block + "\n", doc) if pattern.search(doc) else doc.rstrip() + "\n\n" + block
    DOC.write_text(doc)


def main_recorded(name: str, main: Callable[[], None]) -> None:
    """Run a benchmark's ``main``; with ``--record`` among the arguments (taken out before ``main`` reads
    them), what it prints becomes the block ``name``."""
    if "--record" not in sys.argv[1:]:
        main()
        return
    sys.argv.remove("--record")
    command = "python " + " ".join(sys.argv) + " --record"
    printed = io.StringIO()

    class Tee(io.TextIOBase):
        def write(self, text: str) -> int:
            sys.__stdout__.write(text)
            return printed.write(text)

    with contextlib.redirect_stdout(Tee()):
        main()
    record(name, printed.getvalue(), command)
