"""The replay wire format: arrays come back as recorded, aligned for zero-copy views."""

from __future__ import annotations

import numpy as np
import pytest

from backend.replay.wire import FORMAT, PayloadError, decode_payload, encode_payload


def test_arrays_and_header_round_trip_as_float32_views_aligned_to_8_bytes() -> None:
    rng = np.random.default_rng(0)
    arrays = {
        "t_s": np.arange(7) / 50.0,
        "odd": rng.normal(size=(7, 3)),  # 84 bytes: the next array needs padding
        "qpos": rng.normal(size=(7, 16)).astype(np.float32),
        "empty": np.zeros((0, 2, 4)),
    }
    data = encode_payload({"episode_id": "é-1", "events": [{"t_s": 0.5}]}, arrays)
    header, decoded = decode_payload(data)
    assert header["episode_id"] == "é-1" and header["format"] == FORMAT
    assert [a["name"] for a in header["arrays"]] == list(arrays)
    length = int.from_bytes(data[4:8], "little")
    blob = 8 + length + (-(8 + length)) % 8
    for entry in header["arrays"]:
        assert (blob + entry["offset"]) % 8 == 0, entry
    for name, array in arrays.items():
        assert decoded[name].dtype == np.float32 and decoded[name].shape == array.shape
        np.testing.assert_array_equal(decoded[name], array.astype(np.float32))


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"DFR", "cut short"),
        (b"MCAP\x02\x00\x00\x00{}", "magic"),
        (b"DFRP\x02\x00\x00\x00{}", "format"),
        (b"DFRP\x03\x00\x00\x00{{}", "not JSON"),
    ],
)
def test_bytes_that_are_not_a_payload_are_refused(data: bytes, message: str) -> None:
    with pytest.raises(PayloadError, match=message):
        decode_payload(data)


def test_an_array_cut_short_is_refused() -> None:
    data = encode_payload({}, {"qpos": np.ones((10, 4))})
    with pytest.raises(PayloadError, match="'qpos' is cut short"):
        decode_payload(data[:-8])
