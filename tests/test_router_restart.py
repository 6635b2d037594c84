"""The router is killed (-9) mid-replay and restarted on the same endpoint: nothing is lost.

Real processes over a real loopback router (`services.launcher.start_system`). While the router is
away zenoh drops every publication (puts return at once, checked in docs/services.md); the services
count those puts (`published_offline_<stream>`), reconnect on their own (`reconnects`), resync from
the producers' journals (`recovered`) and the recorder re-fetches every journal, so the recorded
outputs equal the offline pipeline bit for bit (the same check as the uninterrupted runs in
tests/test_services_zenoh.py). Waits are conditions with deadlines.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.catalog import PIPELINE
from services.compare import diff_outputs, recorded_messages
from services.launcher import LaunchError, System, start_system
from services.observe import collect_status

pytestmark = pytest.mark.zenoh
REC = str(Path(__file__).resolve().parents[1] / "recordings" / "aces.mcap")
SERVICES = (*PIPELINE, "ingest")


def restart_router(system: System, deadline_s: float = 30.0) -> None:
    """SIGKILL the router, start a new one on the same endpoint (first in the group: stopped last)."""
    group = system.group
    old = next(c for c in group.children if c.name == "router")
    old.proc.kill()
    old.proc.wait(deadline_s)
    group.children.remove(old)
    new = group.start_router(system.endpoint, deadline_s)
    group.children.remove(new)
    group.children.insert(0, new)


@pytest.mark.parametrize(
    "pace",
    [
        pytest.param(["--hz", "100", "--window", "16"], id="100hz-window16"),
        pytest.param(["--rate", "max"], id="rate-max-window256"),
    ],
)
def test_router_kill_minus_9_and_restart_mid_replay_equals_offline(
    tmp_path, offline_reference, pace: list[str]
) -> None:
    limit = 240
    out = tmp_path / "dist.mcap"
    ref = offline_reference(REC, limit)
    extra = lambda name, vehicle: ["-o", str(out)] if name == "recorder" else []  # noqa: E731
    with start_system(["ugv1"], log_dir=tmp_path / "logs", extra=extra) as system:
        obs = system.observer
        system.start_service(
            "ingest",
            "ugv1",
            ["--replay", REC, *pace, "--limit", str(limit), "--wait-for", ",".join(PIPELINE)],
        )
        obs.wait_for(lambda: obs.belief_seq.get("ugv1", -1) >= 60, 60, "belief 60", system.group.check)
        restart_router(system)
        t_back = time.monotonic()

        def not_reconnected() -> list[str]:
            return [n for n in SERVICES if obs.counter(f"ugv1/{n}", "reconnects", 0) < 1]

        try:
            obs.wait_for(lambda: not not_reconnected(), 60, "every service reconnected", system.group.check)
        except LaunchError as exc:
            tails = {n: system.children[f"ugv1/{n}"].tail(15) for n in not_reconnected()}
            raise AssertionError(
                f"{exc}: {not_reconnected()} did not report a reconnect; logs: {tails}"
            ) from None
        print(f"every service reconnected {time.monotonic() - t_back:.2f} s after the new router listened")
        system.wait_recorded({k: len(v) for k, v in ref.items()}, deadline_s=120.0)
        status = collect_status(system.session, "hiermap")  # fresh counters, not the last periodic ones
        diags = {n: status[f"ugv1/{n}"]["diag"].counters for n in SERVICES}
        # bayes's own fresh counter: the observer's live subscription misses the beliefs published
        # while its session was away (it does not resync; the recorder does, checked below)
        assert diags["bayes"]["last_seq"] == limit - 1
    offline_puts = {
        n: sum(v for k, v in c.items() if k.startswith("published_offline_")) for n, c in diags.items()
    }
    recovered = {n: c.get("recovered", 0) + c.get("repairs", 0) for n, c in diags.items()}
    print("puts while the router was away:", offline_puts, "recovered:", recovered)
    assert sum(offline_puts.values()) > 0, "the outage dropped nothing: the test did not test anything"
    assert sum(recovered.values()) > 0
    assert all(c["resyncs"] >= 1 for c in diags.values())
    dist = recorded_messages(str(out))
    assert diff_outputs(ref, dist) == []
    assert len(dist["belief"]) == limit
