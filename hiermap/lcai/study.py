"""Study of ε against image quality (thesis §4.5.8, Fig 4.25–4.30): LCAI on blurred and coarser
copies of the image for several ε; returns one row per (image variant, ε) with the RMS error."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hiermap.lcai.config import LcaiConfig
from hiermap.lcai.evaluation import submap_errors
from hiermap.lcai.optimize import optimize
from hiermap.lcai.render import degrade
from hiermap.types import GeoImage, SubmapConfiguration

VARIANTS = {
    "original": {},
    "blur 2 px": {"blur_px": 2.0},
    "blur 4 px": {"blur_px": 4.0},
    "coarse x2": {"scale": 2.0},
    "coarse x3": {"scale": 3.0},
}


def epsilon_study(
    conf: SubmapConfiguration,
    clouds: list[np.ndarray],
    image: GeoImage,
    gt: np.ndarray,
    epsilons: Sequence[float] = (0.05, 0.2, 0.5, 1.0),
    cfg: LcaiConfig | None = None,
    variants: dict[str, dict] | None = None,
) -> list[dict]:
    cfg = cfg or LcaiConfig()
    rows = []
    for name, kw in (variants or VARIANTS).items():
        img = degrade(image, **kw) if kw else image
        for eps in epsilons:
            res = optimize(conf, clouds, img, cfg.model_copy(update={"epsilon": float(eps)}))
            rms, _ = submap_errors(res.final.poses, gt)
            rows.append(
                {
                    "image": name,
                    "m_per_px": img.m_per_px,
                    "epsilon": float(eps),
                    "rms_m": rms,
                    "rms_px": rms / img.m_per_px,
                    "seconds": res.seconds["total"],
                }
            )
    return rows
