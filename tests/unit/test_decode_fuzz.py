"""Decoding untrusted bytes: whatever arrives, decode returns the expected message or raises DecodeError.

Three sources of payloads, for every message type: raw bytes; msgpack maps of the type's kind whose fields
(its own names and others) hold any msgpack value, nested; and real messages with one field replaced.
"""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.actions import Action
from shared.geometry import CameraModel, Pose2D
from shared.messages import (
    MESSAGE_TYPES,
    ActionCommand,
    CameraInfo,
    DecodeError,
    EpisodeStatus,
    Frame,
    Message,
    Segmentation,
    Task,
    WirePose,
    decode,
    encode,
)

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

scalars = st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2 ** 63), max_value=2 ** 64 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20), st.binary(max_size=40))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=20)
types = st.sampled_from(sorted(MESSAGE_TYPES.values(), key=lambda t: t.kind))


def decodes_or_refuses(payload: bytes, expected: type[Message]) -> None:
    try:
        message = decode(payload, expected)
    except DecodeError as exc:
        assert exc.reason and isinstance(exc.detail, str)
    else:
        assert isinstance(message, expected)


@FUZZ
@given(types, st.binary(max_size=300))
def test_raw_bytes_decode_or_raise_decode_error(expected, payload):
    decodes_or_refuses(payload, expected)


@FUZZ
@given(types, st.data())
def test_maps_of_any_values_under_a_types_own_field_names_decode_or_raise_decode_error(expected, data):
    names = sorted(set(expected.model_fields) | {"schema_version", "robot_id", "seq", "stamp_s", "extra"})
    body = data.draw(st.dictionaries(st.sampled_from(names), values, max_size=len(names)))
    body["kind"] = data.draw(st.one_of(st.just(expected.kind), values))
    decodes_or_refuses(msgpack.packb(body, use_bin_type=True), expected)


def real_messages() -> list[Message]:
    camera = CameraModel(width_px=8, height_px=8)
    frame = Frame(robot_id="r1", seq=3, stamp_s=12.5, episode_id="e1", frame_id=4, step=4,
                  pose=WirePose.of(Pose2D(1.0, -2.0, 0.5)), camera=CameraInfo.of(camera),
                  rgb=np.zeros((8, 8, 3), np.uint8), depth=np.full((8, 8), 2.5, np.float32))
    segmentation = Segmentation(robot_id="r1", seq=3, stamp_s=12.5, episode_id="e1", frame_id=4,
                                camera=CameraInfo.of(camera), instance_ids=np.eye(8, dtype=np.int32),
                                labels={1: "chair"})
    action = ActionCommand(robot_id="r1", seq=1, stamp_s=1.0, episode_id="e1", frame_id=2,
                           action=Action.MOVE_FORWARD)
    task = Task(robot_id="r1", seq=1, stamp_s=1.0, episode_id="e1", goal_category="bed", max_steps=500)
    status = EpisodeStatus(robot_id="r1", seq=1, stamp_s=1.0, episode_id="e1", frame_id=2, steps=2,
                           path_length_m=0.25, outcome="running", timed_out_by={"scores": 1})
    return [frame, action, task, status, segmentation]


@FUZZ
@given(st.sampled_from(real_messages()), st.data())
def test_a_real_message_with_one_field_replaced_by_anything_decodes_or_raises_decode_error(message, data):
    body = msgpack.unpackb(encode(message), raw=False, strict_map_key=False)
    field = data.draw(st.sampled_from(sorted(body)))
    body[field] = data.draw(values)
    decodes_or_refuses(msgpack.packb(body, use_bin_type=True), type(message))


def test_a_schema_version_that_is_a_list_or_a_map_is_refused_as_unknown():
    body = msgpack.unpackb(encode(real_messages()[1]), raw=False)
    for version in ([1], {"v": 1}, 1.0, True, "1"):
        body["schema_version"] = version
        try:
            decode(msgpack.packb(body, use_bin_type=True), ActionCommand)
        except DecodeError as exc:
            assert exc.reason == "unknown_schema"
        else:
            raise AssertionError(f"schema version {version!r} was accepted")


def test_a_structure_nested_far_too_deep_is_refused_not_raised():
    body = msgpack.unpackb(encode(real_messages()[1]), raw=False)
    del body["episode_id"]
    assert len(body) < 15  # a fixmap: its first byte holds its size, so one more entry can be spliced in
    packed = msgpack.packb(body, use_bin_type=True)
    deep = b"\x91" * 100_000 + b"\x00"  # [[[...[0]...]]], 100,000 deep: more than msgpack would pack
    payload = bytes([packed[0] + 1]) + packed[1:] + msgpack.packb("episode_id") + deep
    try:
        decode(payload, ActionCommand)
    except DecodeError:
        pass
    else:
        raise AssertionError("a 100,000-deep list was accepted as an episode id")
