"""Codec benchmark: hiermap-codec/1 against plain pydantic JSON for one laser frame.

The baseline is what a team would write first: a pydantic model with list fields, serialized with
`model_dump_json` and parsed with `model_validate_json` (which also validates types). Timings are
best-of-`repeat` process CPU time per message (robust on a shared machine, where wall-clock time
mostly measures the neighbours); run via `hiermap bench codec`.

`run_cold` times the same decode **cold**: once after each sleep of `gap_ms` (13.3 ms = one frame
at 75 Hz, what a stage does between frames), the median over `number` decodes. On a shared VM the
caches are then cold (other tenants ran meanwhile) and the same code costs many times more: this is
the cost per message on the frame → belief path at a sensor rate, which the hot figure hides.
"""

from __future__ import annotations

import statistics
import time
import timeit
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from schemas import codec
from schemas.messages import Frame


class JsonFrame(BaseModel):
    """The list-based equivalent of `schemas.messages.Frame` (the baseline)."""

    vehicle: str
    seq: int
    stamp_s: float
    ranges_m: list[float]
    angle_min_rad: float
    angle_increment_rad: float
    max_range_m: float
    odom_delta: list[float]
    gt_pose: list[float] | None = None


@dataclass(frozen=True)
class BenchRow:
    name: str
    encode_us: float
    decode_us: float
    bytes: int
    exact: bool

    @property
    def roundtrip_us(self) -> float:
        return self.encode_us + self.decode_us

    @property
    def decodes_per_s(self) -> float:
        return 1e6 / self.decode_us


def sample_frame(beams: int = 361, seed: int = 0) -> Frame:
    """A realistic frame: ranges in [0, 30) m with a few +inf (no return), odometry and ground truth."""
    rng = np.random.default_rng(seed)
    ranges = (rng.random(beams) * 30).astype(np.float32)
    ranges[rng.integers(0, beams, max(1, beams // 50))] = 30.0
    return Frame(
        vehicle="ugv1",
        seq=12345,
        stamp_s=1_700_000_000.123456,
        ranges_m=ranges,
        angle_min_rad=-np.pi / 2,
        angle_increment_rad=np.pi / max(beams - 1, 1),
        max_range_m=30.0,
        odom_delta=rng.normal(0, 0.05, 3),
        gt_pose=rng.normal(0, 10, 3),
    )


def _best(fn: object, number: int, repeat: int) -> float:
    return min(timeit.repeat(fn, number=number, repeat=repeat, timer=time.process_time)) / number * 1e6  # type: ignore[arg-type]


def run(beams: int = 361, number: int = 5000, repeat: int = 5) -> list[BenchRow]:
    """Time encode and decode of one frame with both formats; returns [codec, pydantic-json]."""
    msg = sample_frame(beams)
    data = codec.encode(msg)
    back = codec.decode(data, Frame)
    rows = [
        BenchRow(
            "hiermap-codec/1",
            _best(lambda: codec.encode(msg), number, repeat),
            _best(lambda: codec.decode(data, Frame), number, repeat),
            len(data),
            back == msg,
        )
    ]
    jmsg = JsonFrame(
        vehicle=msg.vehicle,
        seq=msg.seq,
        stamp_s=msg.stamp_s,
        ranges_m=msg.ranges_m.tolist(),
        angle_min_rad=msg.angle_min_rad,
        angle_increment_rad=msg.angle_increment_rad,
        max_range_m=msg.max_range_m,
        odom_delta=msg.odom_delta.tolist(),
        gt_pose=msg.gt_pose.tolist(),
    )
    text = jmsg.model_dump_json()
    jback = JsonFrame.model_validate_json(text)
    exact = np.asarray(jback.ranges_m, np.float32).tobytes() == msg.ranges_m.tobytes()
    rows.append(
        BenchRow(
            "pydantic JSON (lists)",
            _best(jmsg.model_dump_json, number, repeat),
            _best(lambda: JsonFrame.model_validate_json(text), number, repeat),
            len(text),
            exact,
        )
    )
    return rows


def run_cold(beams: int = 361, number: int = 100, gap_ms: float = 13.3) -> dict[str, float]:
    """Median CPU µs of one codec / JSON decode made after a `gap_ms` sleep (cold caches), `number`
    times each: {"codec_us": ..., "json_us": ...}."""
    msg = sample_frame(beams)
    data = codec.encode(msg)
    lists = {name: getattr(msg, name).tolist() for name in ("ranges_m", "odom_delta", "gt_pose")}
    text = JsonFrame(**{**msg.__dict__, **lists}).model_dump_json()
    fns = {
        "codec_us": lambda: codec.decode(data, Frame),
        "json_us": lambda: JsonFrame.model_validate_json(text),
    }
    out = {}
    for name, fn in fns.items():
        times = []
        for _ in range(number):
            time.sleep(gap_ms / 1e3)
            t0 = time.process_time()
            fn()
            times.append(time.process_time() - t0)
        out[name] = statistics.median(times) * 1e6
    return out
