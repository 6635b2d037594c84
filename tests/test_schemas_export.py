"""The committed JSON Schemas (schemas/json/) equal a fresh export (`python -m schemas.export`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import schemas
from schemas.messages import MESSAGE_CLASSES

COMMITTED = Path(schemas.__file__).parent / "json"


def test_committed_schemas_equal_fresh_export(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "schemas.export", str(tmp_path)], capture_output=True, text=True, check=True
    )
    fresh = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    committed = {p.name: p.read_bytes() for p in COMMITTED.glob("*.json")}
    assert len(out.stdout.splitlines()) == len(MESSAGE_CLASSES) == len(fresh)
    assert sorted(fresh) == sorted(committed), "regenerate: python -m schemas.export schemas/json"
    for name, data in fresh.items():
        assert committed[name] == data, f"{name} is stale; regenerate: python -m schemas.export schemas/json"


def test_schemas_are_strict_json_with_ids_and_array_shapes() -> None:
    for cls in MESSAGE_CLASSES:
        doc = json.loads(
            (COMMITTED / f"{cls.SCHEMA}.v{cls.VERSION}.json").read_text(),
            parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)),
        )
        assert doc["title"] == cls.SCHEMA_ID and doc["x-encoding"] == "hiermap-codec/1"
        assert set(doc["properties"]) == set(cls.model_fields)
    frame = json.loads((COMMITTED / "hiermap.Frame.v1.json").read_text())
    assert frame["properties"]["ranges_m"]["x-dtype"] == "float32"
    assert frame["properties"]["ranges_m"]["x-shape"] == ["d"]


def test_export_usage_error() -> None:
    out = subprocess.run([sys.executable, "-m", "schemas.export"], capture_output=True, text=True)
    assert out.returncode == 2 and "usage" in out.stderr
