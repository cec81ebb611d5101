"""Shared by the benchmarks: machine description and writing a section of BENCHMARKS.md.

Each benchmark owns one section, delimited by ``<!-- bench:NAME -->`` / ``<!-- /bench:NAME -->``,
and rewrites only that section, so benchmarks can be rerun one at a time.
"""
from __future__ import annotations

import os
import platform
import re
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / 'BENCHMARKS.md'
HEADER = ('# Benchmarks\n\nWritten by the scripts in `bench/`; '
          'each section is rewritten by its own script.\n')


def machine() -> str:
    """One line naming the machine: CPU model, cores, memory, Python."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    mem = ''
    try:
        kb = int(Path('/proc/meminfo').read_text().split()[1])
        mem = f', {kb / 2**20:.0f} GiB'
    except (OSError, ValueError, IndexError):
        pass
    return f'{cpu}, {os.cpu_count()} cores{mem}, Python {platform.python_version()}'


def median_time(fn: Callable[[], object], repeats: int = 5) -> float:
    """Median wall time in seconds of ``repeats`` calls of ``fn``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub markdown table."""
    out = ['| ' + ' | '.join(str(h) for h in header) + ' |',
           '|' + '|'.join('---' for _ in header) + '|']
    out += ['| ' + ' | '.join(str(c) for c in r) + ' |' for r in rows]
    return '\n'.join(out)


def write_section(name: str, body: str) -> None:
    """Replace (or append) section ``name`` of BENCHMARKS.md with ``body`` (markdown)."""
    start, end = f'<!-- bench:{name} -->', f'<!-- /bench:{name} -->'
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else HEADER
    stamp = f'_Machine: {machine()}; {time.strftime("%Y-%m-%d")}._'
    block = f'{start}\n{body.rstrip()}\n\n{stamp}\n{end}'
    pattern = re.compile(re.escape(start) + r'.*?' + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _m: block, text)
    else:
        text = text.rstrip() + '\n\n' + block + '\n'
    BENCHMARKS.write_text(text)
