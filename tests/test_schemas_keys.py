"""Key expressions: the table, name validation, wildcard matching, key -> message class."""

from __future__ import annotations

import pytest

from schemas import messages as m
from schemas.errors import MessageError
from schemas.keys import KEY_TABLE, Keys, key_matches, message_class_for_key, split_key


def test_per_vehicle_keys() -> None:
    k = Keys(vehicle="ugv2")
    assert k.frame == "hiermap/ugv2/frame"
    assert k.label == "hiermap/ugv2/label"
    assert k.eigen_frame == "hiermap/ugv2/eigen/frame"
    assert k.eigen_model == "hiermap/ugv2/eigen/model"
    assert k.belief == "hiermap/ugv2/belief"
    assert k.loop == "hiermap/ugv2/loop"
    assert k.verify == "hiermap/ugv2/verify"
    assert k.map_config == "hiermap/ugv2/map/config"
    assert k.map_cloud(12) == "hiermap/ugv2/map/cloud/12"
    assert k.diag == "hiermap/ugv2/diag"
    assert (k.query_node, k.query_map, k.query_history) == (
        "hiermap/ugv2/query/node",
        "hiermap/ugv2/query/map",
        "hiermap/ugv2/query/history",
    )
    assert k.alive("bayes") == "hiermap/ugv2/alive/bayes"
    assert k.uav_image("uav3") == "hiermap/uav/uav3/image"
    assert Keys(prefix="lab/run-7").frame == "lab/run-7/ugv1/frame"


def test_wildcards_match_what_they_should() -> None:
    k = Keys()
    assert k.all_vehicles_belief == "hiermap/*/belief"
    assert key_matches(k.all_vehicles_belief, Keys(vehicle="ugv9").belief)
    assert not key_matches(k.all_vehicles_belief, k.frame)
    assert key_matches(k.all_vehicles_map, k.map_cloud(3)) and key_matches(k.all_vehicles_map, k.map_config)
    assert key_matches(k.all_uav_images, k.uav_image("uav2"))
    assert key_matches(k.everything, k.eigen_model)
    assert key_matches(k.all_vehicles_alive, k.alive("lcai"))
    assert not key_matches("hiermap/*/eigen/model", "hiermap/ugv1/eigen/frame")


@pytest.mark.parametrize("bad", ["", "ugv 1", "ugv/1", "ü", "a*", "uav"])
def test_vehicle_names_validated(bad: str) -> None:
    with pytest.raises(MessageError, match="vehicle"):
        Keys(vehicle=bad)


def test_bad_prefix_and_ids() -> None:
    with pytest.raises(MessageError, match="prefix"):
        Keys(prefix="hier map")
    with pytest.raises(MessageError, match="submap_id"):
        Keys().map_cloud(-1)
    with pytest.raises(MessageError, match="service"):
        Keys().alive("a/b")


def test_key_table_maps_keys_to_classes() -> None:
    k = Keys(vehicle="ugv3")
    expected = {
        k.frame: m.Frame,
        k.label: m.Label,
        k.eigen_frame: m.EigenFrame,
        k.eigen_model: m.EigenModel,
        k.belief: m.Belief,
        k.loop: m.LoopEvent,
        k.verify: m.Verification,
        k.map_config: m.SubmapConfiguration,
        k.map_cloud(4): m.SubmapCloud,
        k.diag: m.Diagnostics,
        k.query_node: m.NodeQueryReply,
        k.uav_image("uav1"): m.GeoImage,
    }
    for key, cls in expected.items():
        assert message_class_for_key(key) is cls, key
    assert set(KEY_TABLE.values()) | {m.GeoImage} == set(m.MESSAGE_CLASSES)
    assert split_key(k.eigen_model) == ("ugv3", "eigen/model")
    with pytest.raises(MessageError, match="no known message"):
        message_class_for_key("hiermap/ugv1/teleport")
    with pytest.raises(MessageError, match="not under the prefix"):
        message_class_for_key("other/ugv1/frame")


def test_cross_vehicle_keys_are_typed_for_the_recorder() -> None:
    from schemas.keys import message_class_for_key
    from schemas.messages import Belief, NodeQueryReply

    assert message_class_for_key("hiermap/ugv2/cross/ugv1/belief") is Belief
    assert message_class_for_key("hiermap/ugv2/cross/ugv1/query/node") is NodeQueryReply
