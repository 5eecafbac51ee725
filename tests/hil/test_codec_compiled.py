"""The compiled pack/unpack of hil.codec (shifts and masks from cantools' layout) gives the
same bytes and the same decoded values as cantools itself, for every message of the DBC."""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.codec import FrameCodec, FrameError, e2e_crc

FAST, REF = FrameCodec(), FrameCodec(compiled=False)
NAMES = [s.name for s in REF.specs]


def test_every_message_of_the_dbc_is_compiled():
    assert all(FAST._layouts[n] is not None for n in NAMES)
    assert all(REF._layouts[n] is None for n in NAMES)


@st.composite
def raw_frames(draw):
    name = draw(st.sampled_from(NAMES))
    spec = REF.spec(name)
    values = {s.name: draw(st.integers(s.raw_min, s.raw_max)) for s in spec.signals}
    return name, values, draw(st.integers(0, 14))


@st.composite
def scaled_frames(draw):
    name = draw(st.sampled_from(NAMES))
    spec = REF.spec(name)
    values = {}
    for s in spec.signals:
        if s.integer:
            values[s.name] = draw(st.integers(int(s.minimum), int(s.maximum)))
        else:
            values[s.name] = draw(st.floats(s.minimum, s.maximum, allow_nan=False))
    return name, values, draw(st.integers(0, 14))


@settings(max_examples=400, deadline=None)
@given(raw_frames())
def test_raw_encode_and_decode_match_cantools(case):
    name, values, counter = case
    a = FAST.encode(name, values, counter, scaling=False)
    b = REF.encode(name, values, counter, scaling=False)
    assert bytes(a.data) == bytes(b.data)
    for scaling in (False, True):
        da, db = FAST.decode(a, scaling=scaling), REF.decode(a, scaling=scaling)
        assert da == db and list(da.signals) == list(db.signals)  # same values, same key order


@settings(max_examples=400, deadline=None)
@given(scaled_frames())
def test_scaled_encode_matches_cantools(case):
    name, values, counter = case
    assert bytes(FAST.encode(name, values, counter).data) == bytes(REF.encode(name, values, counter).data)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(NAMES), st.binary(min_size=7, max_size=7))
def test_any_crc_valid_payload_decodes_alike(name, body):
    spec = REF.spec(name)
    data = bytearray(b"\0" + body)
    data[0] = e2e_crc(spec.data_id, data)
    msg = can.Message(arbitration_id=spec.frame_id, is_extended_id=False, dlc=8, data=data)
    outcomes = []
    for codec in (FAST, REF):
        try:
            outcomes.append(("ok", codec.decode(msg, scaling=False)))
        except FrameError as exc:  # the same error class and message from both paths
            outcomes.append((type(exc), str(exc)))
    assert outcomes[0] == outcomes[1]
