"""Reading a CARMEN log file (plain or gzip, detected by magic bytes) into parsed records.

Lines are decoded as latin-1 (never fails; garbage then fails number parsing with a line number).
With `skip_bad`, lines that do not fit their message layout are skipped and listed as
(line number, problem); otherwise the first one raises `CarmenFormatError`. Unread message types
(NEFF, SYNC, TRUEPOS, …) are counted by name.
"""

from __future__ import annotations

import gzip
import io
import os
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from hiermap.errors import InputError
from hiermap.importers.carmen_messages import CarmenFormatError, Record, parse_line


def _open_lines(path: Path) -> tuple[io.BufferedReader, io.TextIOBase]:
    raw = open(path, "rb")  # noqa: SIM115 - closed by the caller
    magic = raw.peek(2)[:2]
    stream = gzip.GzipFile(fileobj=raw) if magic == b"\x1f\x8b" else raw
    return raw, io.TextIOWrapper(stream, encoding="latin-1", newline=None)


def read_records(
    path: Path, skip_bad: bool, on_progress: Callable[[int, int], None] | None
) -> tuple[list[Record], int, list[tuple[int, str]], Counter]:
    """(records in file order, lines read, skipped lines, ignored message counts)."""
    records: list[Record] = []
    skipped: list[tuple[int, str]] = []
    ignored: Counter = Counter()
    total = os.path.getsize(path)
    raw, text = _open_lines(path)
    line_no = 0
    try:
        with raw, text:
            for line_no, line in enumerate(text, start=1):
                try:
                    rec = parse_line(line, line_no, str(path))
                except CarmenFormatError as exc:
                    if not skip_bad:
                        raise
                    skipped.append((line_no, exc.problem))
                    continue
                if rec is None:
                    name = line.split(maxsplit=1)[0] if line.strip() else ""
                    if name and not name.startswith("#"):
                        ignored[name] += 1
                else:
                    records.append(rec)
                if on_progress is not None and line_no % 2000 == 0:
                    on_progress(raw.tell(), total)
    except (EOFError, OSError, gzip.BadGzipFile) as exc:
        raise InputError(f"{path}: cannot read the log after line {line_no}: {exc}") from exc
    if on_progress is not None:
        on_progress(total, total)
    return records, line_no, skipped, ignored
