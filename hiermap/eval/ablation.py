"""Ablation study of the method (method.md §2–§4 "report both / must be measured"; thesis Fig 3.20).

Each variant is a set of dotted `PipelineConfig` overrides applied to a base config; the pipeline
is run in memory on the same frames and only our method is scored (node level, per radius). The
default study (`DEFAULT_VARIANTS`):

* λ ∈ {3, 5, 20, 40, 80, 150, 300} (`eigenspace.n_components`; λ > d is clipped by the stage or
  reported as an error row);
* thesis vs normalized observation model (`bayes.observation_model` = thesis | gaussian);
* viewpoint alignment on / off (`alignment.enabled`);
* wavelet+heading vs heading-only segmentation (heading-only: `segmentation.appearance_threshold_m`
  set to 1e9, so δ_app never fires);
* geometric verification (`hiermap.verify`, not in the thesis) off (the filter alone, thesis-pure),
  on the MAP node only, on the MAP node and its chain neighbours and re-ranking the filter's top-k
  nodes (each with the default global appearance search), and the claim only (`verify=claim`: no
  global search);
* each component of the default verify stage switched off alone (`verify-no-*`: nearest-frame
  naming, box factor, match propagation, free-space, spread and heading factors; heading-drift
  tracking, its position factor, drift-corrected naming), and the two opt-ins switched on
  (`verify+context`: the multi-scan context check; `verify+box-reg-std`: the box factor on the
  inverse-variance mean heading, 0.03 rad).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hiermap.errors import ConfigError, HiermapError

log = logging.getLogger(__name__)

DEFAULT_VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    **{f"lambda={k}": {"eigenspace.n_components": k} for k in (3, 5, 20, 80, 150, 300)},
    "obs=thesis": {"bayes.observation_model": "thesis"},
    "obs=gaussian": {"bayes.observation_model": "gaussian"},
    "alignment=on": {"alignment.enabled": True},
    "alignment=off": {"alignment.enabled": False},
    "segmentation=heading-only": {"segmentation.appearance_threshold_m": 1e9},
    "verify=off": {"verify.enabled": False},
    "verify=map": {"verify.candidates": "map", "verify.frames_per_node": 3},
    "verify=neighbours": {"verify.candidates": "neighbours"},
    "verify=topk": {"verify.candidates": "topk", "verify.frames_per_node": 3},
    "verify=claim": {"verify.global_frames": 0},  # only the filter's claim, no global appearance search
    # one component of the default verify stage off at a time (docs/method-impl.md §5)
    "verify-no-nearest": {"verify.nearest_chain_m": 0.0, "verify.nearest_box_decay": 0.0},
    "verify-no-box": {"verify.nearest_box_decay": 0.0},
    "verify-no-propagation": {"verify.propagate_frames": 0},
    "verify-no-freespace": {"verify.freespace_power": 0.0},
    "verify-no-spread": {"verify.spread_power": 0.0},
    "verify-no-heading": {"verify.heading_check": False},
    # the session-5 defaults off alone (docs/method-impl.md §5 step 8): heading-drift tracking between
    # passes (with it its heading and position factors and the drift-corrected naming), the position
    # factor alone, and the drift-corrected nearest-frame naming alone
    "verify-no-drift": {"verify.drift_tracking": False},
    "verify-no-drift-position": {"verify.drift_position_check": False},
    "verify-no-drift-naming": {"verify.nearest_drift_corrected": False},
    # session 7's consistency check of the drift hypothesis off (hiermap.verify.drift_monitor)
    "verify-no-drift-monitor": {"verify.drift_monitor": False},
    # the two opt-ins switched on (§5 steps 8–9; 0.03 rad is the value docs/evaluation.md §7 reports)
    "verify+context": {"verify.context_check": True},
    "verify+box-reg-std": {"verify.drift_box_reg_std_rad": 0.03},
}


def override(cfg: Any, updates: dict[str, Any]) -> Any:
    """A new validated PipelineConfig: `cfg` with dotted-path `updates` (e.g. {"bayes.gamma": 0.5})."""
    data = cfg.model_dump()
    for key, value in updates.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            if not isinstance(node, dict) or p not in node:
                raise ConfigError(f"override {key!r}: no config section {p!r} (sections: {sorted(data)})")
            node = node[p]
        if not isinstance(node, dict) or parts[-1] not in node:
            known = sorted(node) if isinstance(node, dict) else []
            raise ConfigError(f"override {key!r}: unknown key; known here: {known}")
        node[parts[-1]] = value
    try:
        return type(cfg).model_validate(data)
    except Exception as exc:
        errors = getattr(exc, "errors", None)
        if errors:
            e = errors()[0]
            loc = ".".join(str(x) for x in e["loc"])
            raise ConfigError(f"config {loc}={e.get('input')!r}: {e['msg']}") from None
        raise ConfigError(str(exc)) from None


def run_ablation(
    frames: Sequence[Any],
    base_cfg: Any,
    variants: dict[str, dict[str, Any]] | None = None,
    radii: Sequence[float] = (3.0, 5.0),
    exclusion_m: float = 10.0,
    on_variant: Callable[[str], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """{variant: {"overrides": {...}, "radius_3.0": {scores}, ..., "ms_per_frame": x} or {"error": msg}}."""
    from hiermap.eval.suite import RunOutputs, evaluate
    from hiermap.pipeline import run_batch

    out: dict[str, dict[str, Any]] = {}
    for name, upd in (variants or DEFAULT_VARIANTS).items():
        if on_variant:
            on_variant(name)
        row: dict[str, Any] = {"overrides": upd}
        try:
            cfg = override(base_cfg, upd)
            t0 = time.perf_counter()
            steps = run_batch(frames, cfg, skip_rejected=True)
            ms = (time.perf_counter() - t0) * 1e3 / max(len(frames), 1)
            run = RunOutputs(
                frames=[f for f in frames if f.seq in {s.label.seq for s in steps}],
                labels=[s.label for s in steps],
                beliefs=[s.belief for s in steps],
                models=[s.model for s in steps if s.model is not None],
                ms_per_frame=ms,
                pipeline_cfg=cfg,
                verifications=[s.verification for s in steps if s.verification is not None],
            )
            ev = evaluate(run, radii=radii, peers=(), exclusion_m=exclusion_m)
            for key, block in ev.results.items():
                row[key] = block["hiermap"]
            row["ms_per_frame"] = ms
            row["submaps"] = steps[-1].label.submap_id + 1 if steps else 0
            row["nodes"] = steps[-1].label.node_id + 1 if steps else 0
        except (HiermapError, ValueError, np.linalg.LinAlgError) as exc:
            log.warning("variant %s failed: %s", name, exc)
            row["error"] = f"{type(exc).__name__}: {exc}"
        out[name] = row
    return out

