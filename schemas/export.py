"""`python -m schemas.export OUTDIR`: write the JSON Schema of every wire message into OUTDIR.

The committed copy lives in `schemas/json/` (regenerate with `python -m schemas.export schemas/json`);
a test checks it equals a fresh export.
"""

from __future__ import annotations

import sys
from pathlib import Path

from schemas.jsonschema import file_name, json_schema_bytes
from schemas.messages import MESSAGE_CLASSES


def export(outdir: str | Path) -> list[Path]:
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for cls in MESSAGE_CLASSES:
        path = out / file_name(cls)
        path.write_bytes(json_schema_bytes(cls))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        sys.stderr.write("usage: python -m schemas.export OUTDIR\n")
        return 2
    for path in export(args[0]):
        sys.stdout.write(f"{path}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
