"""Shared fixtures: a real loopback Zenoh router on a free port, bundled short recordings, and the
offline reference outputs computed in a process with the services' BLAS threading.

* `zenoh_router` — `python -m services.cli router --listen tcp/127.0.0.1:<free>` as a real process;
  yields the endpoint once the port accepts connections; SIGINT (then SIGKILL) on teardown.
* `offline_reference(recording, limit)` — `services.compare.write_offline` in a child process
  (cached per session), returned as {stream: [messages]}.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

# One BLAS thread, as the CLI and the services use (services/cli/__init__.py): in-process
# run_batch is ~30x slower with a thread pool on the shared cores, and a different thread count
# may round differently from the child processes the tests compare against. Nothing above loads
# numpy, so this takes effect for every test module.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

REPO = Path(__file__).resolve().parents[1]
RECORDINGS = REPO / "recordings"


@pytest.fixture
def zenoh_router(tmp_path: Path) -> Iterator[str]:
    from services.launcher import child_env, free_endpoint, wait_port

    endpoint = free_endpoint()
    log = open(tmp_path / "router.log", "wb")  # noqa: SIM115
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "router", "--listen", endpoint],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=child_env(),
    )

    def alive() -> None:
        if proc.poll() is not None:
            raise RuntimeError(f"router exited: {(tmp_path / 'router.log').read_text()}")

    try:
        wait_port(endpoint, 30.0, alive)
        yield endpoint
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()


@pytest.fixture(scope="session")
def offline_reference(
    tmp_path_factory: pytest.TempPathFactory,
) -> Callable[[str, int | None], dict[str, Any]]:
    from services.compare import recorded_messages
    from services.launcher import child_env

    cache: dict[tuple[str, int | None], dict[str, Any]] = {}

    def get(recording: str, limit: int | None = None) -> dict[str, Any]:
        key = (recording, limit)
        if key not in cache:
            out = tmp_path_factory.mktemp("offline") / "offline.mcap"
            cmd = [sys.executable, "-m", "services.compare", recording, str(out)] + (
                [str(limit)] if limit else []
            )
            subprocess.run(cmd, check=True, env=child_env(), cwd=REPO, timeout=300)
            cache[key] = recorded_messages(str(out))
        return cache[key]

    return get
