"""Zenoh key expressions of hiermap: the ONE place they are spelled (architecture.md, Dataflow).

    <prefix>/<vehicle>/frame | label | eigen/frame | eigen/model | belief | loop | verify | diag
    <prefix>/<vehicle>/map/config | map/cloud/<submap_id> | skip/<service>
    <prefix>/<vehicle>/query/node | query/map | query/history        (queryables)
    <prefix>/<vehicle>/alive/<service>                               (liveliness tokens)
    <prefix>/uav/<uav>/image

`KEY_TABLE` maps each suffix to the message class published there; `message_class_for_key` uses it
(the recorder, recordings and `decode_any` callers). `key_matches` implements Zenoh's `*` / `**`
wildcard matching for filtering recorded topics.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from schemas.base import WireMessage
from schemas.errors import MessageError
from schemas.messages import (
    Belief,
    Diagnostics,
    EigenFrame,
    EigenModel,
    Frame,
    GeoImage,
    Label,
    LoopEvent,
    NodeQueryReply,
    SubmapCloud,
    SubmapConfiguration,
    Verification,
)

_CHUNK = re.compile(r"^[A-Za-z0-9_-]+$")
RESERVED_VEHICLES = frozenset({"uav"})  # `<prefix>/uav/...` holds the UAV images

KEY_TABLE: dict[str, type[WireMessage]] = {
    "frame": Frame,
    "label": Label,
    "eigen/frame": EigenFrame,
    "eigen/model": EigenModel,
    "belief": Belief,
    "loop": LoopEvent,
    "verify": Verification,  # geometric verification of the belief (verify stage, off the hot path)
    "map/config": SubmapConfiguration,
    "map/cloud/*": SubmapCloud,
    "diag": Diagnostics,
    "skip/*": Diagnostics,  # stage `*` dropped this seq (its process() rejected it): releases ingest credit
    "query/node": NodeQueryReply,
    "query/map": SubmapConfiguration,
    "cross/*/belief": Belief,  # the vehicle's place in peer `*`'s map (fleet crossloc stage)
    "cross/*/query/node": NodeQueryReply,
    "cross/*/verify": Verification,  # the cross claim's registration (T_matched_scan in the peer's frame)
}
"""Per-vehicle key suffix (after `<prefix>/<vehicle>/`) -> message class."""
UAV_IMAGE_SUFFIX = "image"  # after `<prefix>/uav/<uav>/`


def check_name(value: str, what: str = "vehicle") -> str:
    """Validate a vehicle / UAV / service name (one key chunk: `[A-Za-z0-9_-]+`)."""
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise MessageError(
            f"{what}: {value!r} is not a valid name; use letters, digits, '_' or '-' (e.g. 'ugv1')"
        )
    return value


def check_prefix(prefix: str) -> str:
    parts = prefix.split("/") if isinstance(prefix, str) else [""]
    if not all(_CHUNK.match(p) for p in parts):
        raise MessageError(
            f"prefix: {prefix!r} must be '/'-separated chunks of letters, digits, '_' or '-' (e.g. 'hiermap')"
        )
    return prefix


@dataclass(frozen=True)
class Keys:
    """Key expressions for one vehicle under one prefix, e.g. `Keys(vehicle="ugv2").belief`."""

    prefix: str = "hiermap"
    vehicle: str = "ugv1"

    def __post_init__(self) -> None:
        check_prefix(self.prefix)
        check_name(self.vehicle)
        if self.vehicle in RESERVED_VEHICLES:
            raise MessageError(f"vehicle: {self.vehicle!r} is reserved for UAV image keys; pick another name")

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.vehicle}"

    @property
    def frame(self) -> str:
        return f"{self.base}/frame"

    @property
    def label(self) -> str:
        return f"{self.base}/label"

    @property
    def eigen_frame(self) -> str:
        return f"{self.base}/eigen/frame"

    @property
    def eigen_model(self) -> str:
        return f"{self.base}/eigen/model"

    @property
    def belief(self) -> str:
        return f"{self.base}/belief"

    @property
    def loop(self) -> str:
        return f"{self.base}/loop"

    @property
    def verify(self) -> str:
        return f"{self.base}/verify"

    @property
    def map_config(self) -> str:
        return f"{self.base}/map/config"

    def map_cloud(self, submap_id: int) -> str:
        if isinstance(submap_id, bool) or not isinstance(submap_id, int) or submap_id < 0:
            raise MessageError(f"submap_id: {submap_id!r} must be a non-negative integer")
        return f"{self.base}/map/cloud/{submap_id}"

    @property
    def map_all(self) -> str:
        """Every map key of this vehicle (config and all clouds)."""
        return f"{self.base}/map/**"

    @property
    def diag(self) -> str:
        return f"{self.base}/diag"

    def skip(self, service: str) -> str:
        """Skip markers of one stage: one `Diagnostics` per seq its `process()` rejected."""
        return f"{self.base}/skip/{check_name(service, 'service')}"

    @property
    def skip_all(self) -> str:
        return f"{self.base}/skip/*"

    @property
    def query_node(self) -> str:
        return f"{self.base}/query/node"

    @property
    def query_map(self) -> str:
        return f"{self.base}/query/map"

    @property
    def query_history(self) -> str:
        return f"{self.base}/query/history"

    def alive(self, service: str) -> str:
        return f"{self.base}/alive/{check_name(service, 'service')}"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/*"

    def uav_image(self, uav: str = "uav1") -> str:
        return f"{self.prefix}/uav/{check_name(uav, 'uav')}/image"

    # --- wildcards over every vehicle ---------------------------------------------------------
    def all_vehicles(self, suffix: str) -> str:
        """`<prefix>/*/<suffix>`: one stream of every vehicle (e.g. `all_vehicles("eigen/model")`)."""
        return f"{self.prefix}/*/{suffix}"

    @property
    def all_vehicles_frame(self) -> str:
        return self.all_vehicles("frame")

    @property
    def all_vehicles_belief(self) -> str:
        return self.all_vehicles("belief")

    @property
    def all_vehicles_loop(self) -> str:
        return self.all_vehicles("loop")

    @property
    def all_vehicles_eigen_model(self) -> str:
        return self.all_vehicles("eigen/model")

    @property
    def all_vehicles_map(self) -> str:
        return f"{self.prefix}/*/map/**"

    @property
    def all_vehicles_diag(self) -> str:
        return self.all_vehicles("diag")

    @property
    def all_vehicles_alive(self) -> str:
        return f"{self.prefix}/*/alive/*"

    @property
    def all_uav_images(self) -> str:
        return f"{self.prefix}/uav/*/image"

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match of a concrete key against a pattern: `*` is one chunk, `**` any number."""
    return _match(pattern.split("/"), key.split("/"))


def _match(p: list[str], k: list[str]) -> bool:
    if not p:
        return not k
    head = p[0]
    if head == "**":
        return any(_match(p[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (head == "*" or head == k[0]) and _match(p[1:], k[1:])


def split_key(key: str, prefix: str = "hiermap") -> tuple[str, str]:
    """`"hiermap/ugv1/eigen/model"` -> `("ugv1", "eigen/model")`; UAV keys give `("uav/<u>", "image")`."""
    head = prefix + "/"
    if not key.startswith(head):
        raise MessageError(f"key: {key!r} is not under the prefix {prefix!r}")
    rest = key[len(head) :].split("/")
    if len(rest) >= 3 and rest[0] == "uav":
        return f"uav/{rest[1]}", "/".join(rest[2:])
    if len(rest) < 2:
        raise MessageError(f"key: {key!r} has no '<vehicle>/<stream>' part after {head!r}")
    return rest[0], "/".join(rest[1:])


def message_class_for_key(key: str, prefix: str = "hiermap") -> type[WireMessage]:
    """The message class published on a concrete key (raises MessageError for unknown keys)."""
    owner, suffix = split_key(key, prefix)
    if owner.startswith("uav/"):
        if suffix == UAV_IMAGE_SUFFIX:
            return GeoImage
    else:
        for pattern, cls in KEY_TABLE.items():
            if key_matches(pattern, suffix):
                return cls
    raise MessageError(
        f"key: {key!r} carries no known message (known suffixes: {sorted(KEY_TABLE)}, "
        f"uav/<u>/{UAV_IMAGE_SUFFIX})"
    )
