"""Write one benchmark's section of docs/BENCHMARKS.md.

Each benchmark owns the text between ``<!-- BEGIN name -->`` and
``<!-- END name -->``; running one benchmark rewrites only its section.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH_MD = ROOT / "docs" / "BENCHMARKS.md"
HEADER = """# Benchmarks

Every figure here was measured on the machine named in its section by the
command shown there; peers were measured in the same run.  Re-run a
benchmark to refresh its section (the others are kept).

"""


def machine_line() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, "
            f"measured {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')}")


def write_section(name: str, markdown: str, path: Path = BENCH_MD) -> None:
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    text = path.read_text("utf-8") if path.exists() else HEADER
    block = f"{begin}\n{markdown.rstrip()}\n{end}"
    if begin in text and end in text:
        pre = text.split(begin, 1)[0]
        post = text.split(end, 1)[1]
        text = pre + block + post
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text, "utf-8")
    tmp.replace(path)
