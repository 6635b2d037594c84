"""`hiermap bench fleet`: two UGVs replaying at --rate max at once over one real loopback router."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.zenoh
REPO = Path(__file__).resolve().parents[1]


def test_two_vehicles_at_rate_max_lose_no_frame() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "bench", "fleet", "recordings/aces.mcap",
         "--vehicles", "ugv1,ugv2", "--limit", "80", "--json"],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads(out.stdout[out.stdout.index("{"):])
    assert set(result["vehicles"]) == {"ugv1", "ugv2"}
    for v in result["vehicles"].values():
        assert v["published"] == 80 and v["beliefs"] == 80 and v["lost"] == 0
        assert v["fps"] > 0
    assert result["lost"] == 0 and result["aggregate_fps"] > 0
