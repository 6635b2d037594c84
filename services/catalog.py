"""The service catalog: name → (settings class, stage class), and `run_service`, the body of
`hiermap service <name>`: settings from env + CLI, keys, stage, runtime, signals, run.

Pipeline stages (one process each, per vehicle): ingest → segmentation → eigenspace → bayes, then
verify (geometric check of the belief, off the frame → belief path), plus lcai (submap
configuration), recorder (MCAP journal + history queries), uav (aerial image) and crossloc (fleet:
relocalization in another vehicle's published map).
"""

from __future__ import annotations

import importlib
import logging
import os
from typing import Any

from hiermap.errors import ConfigError, InputError
from services.settings import ServiceSettings, load_settings

log = logging.getLogger(__name__)

# name -> (module, stage class, settings class name or None for ServiceSettings)
SERVICES: dict[str, tuple[str, str, str | None]] = {
    "ingest": ("services.ingest", "IngestStage", "IngestSettings"),
    "segmentation": ("services.segmentation", "SegmentationStage", None),
    "eigenspace": ("services.eigenspace", "EigenspaceStage", None),
    "bayes": ("services.bayes", "BayesStage", None),
    "verify": ("services.verify", "VerifyStage", "VerifySettings"),  # ICP check of the belief, lags if slower
    "lcai": ("services.lcai", "LcaiStage", None),
    "recorder": ("services.recorder", "RecorderStage", "RecorderSettings"),
    "uav": ("services.uav", "UavStage", "UavSettings"),
    "crossloc": ("services.crossloc", "CrossLocStage", "CrossLocSettings"),  # fleet: in a peer's map
}
# Services off the frame → belief path yield the CPU to it (2 shared cores): lower priority; verify
# (~2-5 ms of ICP per frame, more than the whole frame → belief path) the most.
DEFAULT_NICE = {"recorder": 5, "lcai": 5, "uav": 5, "verify": 10}
# Linux SCHED_IDLE: runs only on CPU time nothing else wants (a nice level still takes a weighted share
# from the frame -> belief path: Intel at --rate max 680 -> 425 frames/s with verify at nice 10)
IDLE_SCHED = ("verify",)
PIPELINE = ("segmentation", "eigenspace", "bayes", "verify", "lcai", "recorder")  # started before ingest


def resolve(name: str) -> tuple[type[ServiceSettings], type]:
    if name not in SERVICES:
        raise ConfigError(f"service {name!r} is not one of {', '.join(SERVICES)}")
    module_name, stage_name, settings_name = SERVICES[name]
    module = importlib.import_module(module_name)
    settings_cls = getattr(module, settings_name) if settings_name else ServiceSettings
    return settings_cls, getattr(module, stage_name)


def run_service(name: str, **overrides: Any) -> None:
    """Run one service in this process until SIGINT/SIGTERM."""
    import faulthandler
    import signal

    from schemas.errors import MessageError
    from schemas.keys import Keys
    from services.stage import StageRuntime

    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1 <pid>`: stacks into the log
    settings_cls, stage_cls = resolve(name)
    settings = load_settings(settings_cls, **overrides)
    try:
        keys = Keys(settings.prefix, settings.vehicle)
    except MessageError as exc:
        raise InputError(str(exc)) from None
    nice = settings.nice if settings.nice is not None else DEFAULT_NICE.get(name, 0)
    if nice:
        os.nice(nice)
    if name in IDLE_SCHED and settings.nice is None and hasattr(os, "SCHED_IDLE"):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # threads started later inherit it
    stage = stage_cls(settings, keys)
    runtime = StageRuntime(stage, settings, keys)
    runtime.install_signal_handlers()
    profile_dir = os.environ.get("HIERMAP_PROFILE_DIR")
    if not profile_dir:
        runtime.run()
        return
    import cProfile  # developer aid: the main loop's profile, written on a clean stop
    import time

    # HIERMAP_PROFILE_CLOCK=cpu: the main thread's CPU time (time.thread_time) instead of wall time, so
    # waiting (and being descheduled on a busy machine) does not count: where the CPU per frame goes
    cpu_clock = os.environ.get("HIERMAP_PROFILE_CLOCK", "wall") == "cpu"
    with cProfile.Profile(time.thread_time) if cpu_clock else cProfile.Profile() as prof:
        runtime.run()
    prof.dump_stats(os.path.join(profile_dir, f"{settings.vehicle}_{name}.prof"))
