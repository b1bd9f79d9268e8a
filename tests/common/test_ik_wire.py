"""`services.common.ik_wire`: binary IK batches and answers round-trip bit for bit, and every
malformed header or buffer is refused with a `WireError` naming what is wrong."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from services.common import ik_wire
from services.common.ik_wire import IKBatch, IKBatchAnswer, WireError


def _batch(**kw) -> IKBatch:
    rng = np.random.default_rng(0)
    args = {"kind": ik_wire.POSES, "targets": rng.normal(size=(5, 7)), "robot": "arm1"}
    return IKBatch(**{**args, **kw})


def test_a_request_round_trips_bit_for_bit():
    rng = np.random.default_rng(1)
    for batch in (
        IKBatch(ik_wire.TARGETS, rng.normal(size=(1000, 2))),
        IKBatch(ik_wire.RELATIVE, rng.normal(size=(3, 2)), current=np.array([0.1, -0.2])),
        IKBatch(ik_wire.POSITIONS, rng.normal(size=(4, 3)), model_id="m-1.x", aim=False),
        _batch(seeds=rng.normal(size=(5, 7)), aim=True, trace_id="http-123", model_id="abc"),
    ):
        raw = ik_wire.encode_request(batch)
        assert ik_wire.is_wire(raw) and len(raw) % 8 == 0
        back = ik_wire.decode_request(raw)
        assert back.kind == batch.kind and back.robot == batch.robot
        assert back.model_id == batch.model_id and back.aim == batch.aim
        assert back.trace_id == batch.trace_id
        assert np.array_equal(back.targets, batch.targets)
        for a, b in ((back.seeds, batch.seeds), (back.current, batch.current)):
            assert (a is None and b is None) or np.array_equal(a, b)
        # views of the payload, no copy
        assert back.targets.base is not None and not back.targets.flags.writeable


def test_an_answer_round_trips_bit_for_bit():
    rng = np.random.default_rng(2)
    for orientation in (None, rng.random(6)):
        answer = IKBatchAnswer(
            rng.normal(size=(6, 7)),
            rng.random(6) > 0.5,
            rng.random(6),
            orientation,
            model_id="m1",
            replica="1",
            elapsed_ms=12.5,
        )
        back = ik_wire.decode_answer(ik_wire.encode_answer(answer))
        assert np.array_equal(back.joint_positions, answer.joint_positions)
        assert np.array_equal(back.reachable, answer.reachable) and back.reachable.dtype == bool
        assert np.array_equal(back.position_error_m, answer.position_error_m)
        assert (orientation is None and back.orientation_error_rad is None) or np.array_equal(
            back.orientation_error_rad, orientation
        )
        assert (back.model_id, back.replica, back.elapsed_ms) == ("m1", "1", 12.5)


def test_rows_between_slices_targets_and_seeds_alike():
    batch = _batch(seeds=np.arange(35.0).reshape(5, 7))
    part = batch.rows_between(1, 3)
    assert part.rows == 2 and np.array_equal(part.seeds, batch.seeds[1:3])
    assert np.array_equal(part.targets, batch.targets[1:3]) and part.robot == "arm1"


GOOD = ik_wire.encode_request(_batch(model_id="m1", trace_id="t"))


def _patched(offset: int, fmt: str, value) -> bytes:
    raw = bytearray(GOOD)
    struct.pack_into(fmt, raw, offset, value)
    return bytes(raw)


@pytest.mark.parametrize(
    "raw, field, words",
    [
        (b"", "header", "header"),
        (GOOD[:10], "header", "header"),
        (b"XXXX" + GOOD[4:], "header", "magic"),
        (b'{"targets": [[0.5, 0.3]]}', "header", "magic"),
        (_patched(4, "<B", 9), "kind", "unknown request kind 9"),
        (_patched(4, "<B", ik_wire.ANSWER), "kind", "unknown"),
        (_patched(5, "<B", 0x80), "header", "flags"),
        (_patched(6, "<B", 17), "header", "16 joints"),
        (_patched(8, "<I", 0), "rows", "rows"),
        (_patched(8, "<I", ik_wire.MAX_ROWS + 1), "rows", "rows"),
        (_patched(8, "<I", 6), "body", "announces"),
        (GOOD[:-1], "body", "announces"),
        (GOOD + b"\0" * 8, "body", "announces"),
        (_patched(12, "<B", 0), "robot", "robot"),
        (_patched(16, "<4s", b"a/b\x00"), "robot", "robot"),
        (_patched(len(GOOD) - 8, "<d", float("nan")), "targets", "row 4"),
        (_patched(len(GOOD) - 8 * 7 * 5, "<d", float("inf")), "targets", "row 0"),
    ],
)
def test_a_malformed_request_is_refused_naming_the_part(raw, field, words):
    with pytest.raises(WireError) as caught:
        ik_wire.decode_request(raw)
    assert caught.value.field == field, caught.value
    assert words in str(caught.value)


def test_seeds_and_current_together_are_refused():
    raw = bytearray(ik_wire.encode_request(_batch(current=np.zeros(2))))
    raw[6] = 2  # two seed columns announced as well
    with pytest.raises(WireError, match="not both"):
        ik_wire.decode_request(bytes(raw) + b"\0" * 80)


def test_non_finite_seeds_and_current_are_refused():
    seeds = np.zeros((5, 7))
    seeds[3, 2] = np.nan
    with pytest.raises(WireError, match="seeds: row 3"):
        ik_wire.decode_request(ik_wire.encode_request(_batch(seeds=seeds)))
    with pytest.raises(WireError, match="current"):
        ik_wire.decode_request(ik_wire.encode_request(_batch(current=np.array([np.inf]))))


def test_an_encoder_refuses_what_no_decoder_would_take():
    with pytest.raises(WireError, match="targets"):
        ik_wire.encode_request(IKBatch(ik_wire.TARGETS, np.zeros((3, 3))))
    with pytest.raises(WireError, match="robot"):
        ik_wire.encode_request(IKBatch(ik_wire.TARGETS, np.zeros((3, 2)), robot="a b"))
    with pytest.raises(WireError, match="rows"):
        ik_wire.encode_request(IKBatch(ik_wire.TARGETS, np.zeros((0, 2))))
    with pytest.raises(WireError, match="kind"):
        ik_wire.encode_request(IKBatch(7, np.zeros((1, 2))))


def _answer_raw() -> bytes:
    return ik_wire.encode_answer(
        IKBatchAnswer(np.zeros((3, 2)), np.ones(3, bool), np.zeros(3), model_id="m", replica="0")
    )


@pytest.mark.parametrize(
    "mutate, words",
    [
        (lambda raw: raw[:-1], "announces"),
        (lambda raw: raw + b"\0", "announces"),
        (lambda raw: raw[:4] + bytes([ik_wire.TARGETS]) + raw[5:], "not an answer"),
        (lambda raw: raw[:5] + b"\x02" + raw[6:], "flags"),
        (lambda raw: raw[:6] + b"\x00" + raw[7:], "joints"),
        (lambda raw: raw[:-1] + b"\x07", "reachable"),
        (lambda raw: raw[:10], "header"),
    ],
)
def test_a_malformed_answer_is_refused(mutate, words):
    with pytest.raises(WireError, match=words):
        ik_wire.decode_answer(mutate(_answer_raw()))
