"""The status event schema and the parameter schema helpers."""

import math
from dataclasses import dataclass

import pytest
from vlas_common.params import param
from vlas_common.status import EventCounter, decode_event, encode_event, make_event


def test_event_round_trip_keeps_details_and_makes_nan_readable():
    evt = make_event("sim_node", "joint_cmd_rejected", "warn", reason="nan", value=math.nan)
    back = decode_event(encode_event(evt))
    assert back["node"] == "sim_node" and back["level"] == "warn"
    assert back["event"] == "joint_cmd_rejected" and back["reason"] == "nan"
    assert back["value"] == "nan"


def test_bad_level_and_non_event_are_rejected():
    with pytest.raises(ValueError, match="level"):
        make_event("n", "e", "fatal")
    with pytest.raises(ValueError, match="not a status event"):
        decode_event("[1, 2]")


def test_counter_counts_per_event():
    c = EventCounter()
    assert [c.bump("a"), c.bump("a"), c.bump("b")] == [1, 2, 1]


def test_param_fields_keep_description_and_default():
    @dataclass(frozen=True)
    class P:
        rate_hz: float = param(10.0, "publish rate")
        names: list = param(["a"], "names")

    import dataclasses

    f = {x.name: x for x in dataclasses.fields(P)}
    assert f["rate_hz"].metadata["description"] == "publish rate"
    assert P().names == ["a"] and P().names is not P().names
