"""benchmarks/RESULTS.md, the one file every number of the README comes from.

It is made of sections, one per command that measures something, each between
`<!-- NAME: begin (written by COMMAND) -->` and `<!-- NAME: end -->`, each saying its command,
date, machine (CPU model) and configuration. A command rewrites only its own section
(`write_section`); `benchmarks/update_readme.py` copies each section into the README block
`<!-- results:NAME -->` ... `<!-- /results -->` of the same name.
"""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'benchmarks' / 'RESULTS.md'
TITLE = '# ipin-loc benchmarks\n'
SECTION = re.compile(r'<!-- (?P<name>[\w-]+): begin(?: \(written by (?P<by>[^)]*)\))? -->\n'
                     r'(?P<body>.*?)\n<!-- (?P=name): end -->', re.S)


def machine() -> str:
    """'CPU model, N logical CPUs visible, Python X, OS release' of this machine."""
    model = platform.processor() or 'unknown CPU'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return (f'{model}, {os.cpu_count()} logical CPUs visible, Python {platform.python_version()}, '
            f'{platform.system()} {platform.release()}')


def now_utc() -> str:
    return time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())


def provenance(command: str, configuration: str, minutes: float | None = None) -> str:
    """The line every section starts with: command, configuration, date, machine."""
    took = f' in {minutes:.1f} min' if minutes is not None else ''
    return (f'Command: `{command}`{took}. Configuration: {configuration}. Date: {now_utc()}. '
            f'Machine: {machine()}; load average {os.getloadavg()[0]:.1f} at the end (times '
            'measured beside other jobs are pessimistic).')


def sections(text: str) -> dict[str, str]:
    """Section name -> its body (between the markers, without trailing blank lines)."""
    return {m['name']: m['body'].rstrip('\n') for m in SECTION.finditer(text)}


def write_section(name: str, body: str, written_by: str, path: Path = RESULTS) -> None:
    """Replace (or append) section `name` of RESULTS.md; the others stay as they are."""
    text = path.read_text() if path.is_file() else TITLE
    block = (f'<!-- {name}: begin (written by {written_by}) -->\n{body.strip()}\n'
             f'<!-- {name}: end -->')
    match = next((m for m in SECTION.finditer(text) if m['name'] == name), None)
    if match:
        text = text[:match.start()] + block + text[match.end():]
    else:
        text = text.rstrip('\n') + '\n\n' + block + '\n'
    path.write_text(text)
