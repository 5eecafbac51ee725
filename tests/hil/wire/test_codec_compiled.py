"""The compiled pack/unpack of hil.wire.codec (shifts and masks from cantools' layout, and the fast
paths of encode/decode built on it) gives the same bytes, the same decoded values and types and
the same errors as cantools itself, for every message of the DBC."""

from __future__ import annotations

import enum
import math
import types

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.wire.codec import FrameCodec, FrameError
from hil.wire.e2e import e2e_crc


class CountingCodec(FrameCodec):
    """The compiled codec, counting the calls its fast paths hand to the checked paths."""

    handed_over = 0

    def _encode_checked(self, name, signals, counter, scaling):
        self.handed_over += 1
        return super()._encode_checked(name, signals, counter, scaling)

    def _decode_checked(self, frame, scaling):
        self.handed_over += 1
        return super()._decode_checked(frame, scaling)


FAST, REF = CountingCodec(), FrameCodec(compiled=False)
NAMES = [s.name for s in REF.specs]
MESSAGE_FIELDS = [f for f in can.Message.__slots__ if not f.startswith("__")]


class Level(enum.IntEnum):  # an int subclass, as callers may pass
    LOW = 0
    HIGH = 1


def _typed(signals):
    """Decoded values with their types: 1 == 1.0, but an int where cantools gives a float is a
    difference."""
    return [(k, type(v), v) for k, v in signals.items()]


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
        assert _typed(da.signals) == _typed(db.signals) and type(da.counter) is int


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
    for scaling in (False, True):
        outcomes = []
        for codec in (FAST, REF):
            try:
                d = codec.decode(msg, scaling=scaling)
                outcomes.append(("ok", d, _typed(d.signals)))
            except FrameError as exc:  # the same error class and message from both paths
                outcomes.append((type(exc), str(exc)))
        assert outcomes[0] == outcomes[1]


# -- the fast paths against cantools, for valid and invalid input alike -------------------

def _odd_values(s, scaling):
    """Values near and beyond the edges of a signal's range, of the right and wrong types."""
    lo, hi = (s.minimum, s.maximum) if scaling else (s.raw_min, s.raw_max)
    ilo, ihi = math.floor(lo), math.ceil(hi)
    ints = st.one_of(st.integers(ilo - 2, ilo + 2), st.integers(ihi - 2, ihi + 2), st.integers(-(2 ** 70), 2 ** 70))
    floats = st.one_of(st.floats(lo, hi), st.sampled_from([float(ilo), float(ihi), lo - 1e-9, hi + 1e-9, 0.5]),
                       st.sampled_from([math.nan, math.inf, -math.inf, -0.0]))
    others = st.one_of(st.booleans(), st.sampled_from(list(Level)), st.none(), st.text(max_size=2),
                       st.just(b"\x01"), st.just([1]))
    return st.one_of(ints, floats, others)


def _valid_value(s, scaling):
    if not scaling:
        return st.integers(s.raw_min, s.raw_max)
    if s.integer:
        return st.one_of(st.integers(math.ceil(s.minimum), math.floor(s.maximum)), st.booleans())
    return st.one_of(st.floats(s.minimum, s.maximum), st.integers(math.ceil(s.minimum), math.floor(s.maximum)),
                     st.booleans())


@st.composite
def encode_inputs(draw):
    """(name, signals, counter, scaling, plain): mostly valid frames, many with one thing wrong.
    plain: a dict of int/float/bool values and an int counter (what the fast path must take)."""
    name = draw(st.sampled_from(NAMES + ["EHA_NOPE"]))
    scaling = draw(st.booleans())
    specs = REF.spec(name).signals if name != "EHA_NOPE" else ()
    signals = {s.name: draw(_valid_value(s, scaling)) for s in specs}
    for _ in range(draw(st.integers(0, 2))):
        what = draw(st.sampled_from(["value", "value", "value", "drop", "add", "rename"]))
        if what == "add":
            signals["Bogus"] = 0
        elif specs and what == "value":
            s = draw(st.sampled_from(specs))
            signals[s.name] = draw(_odd_values(s, scaling))
        elif signals and what in ("drop", "rename"):
            key = draw(st.sampled_from(sorted(signals)))
            value = signals.pop(key)
            if what == "rename":
                signals[key + "X"] = value
    counter = draw(st.one_of(st.integers(0, 14), st.integers(0, 14), st.integers(-2, 16), st.booleans(),
                             st.sampled_from([3.0, None, Level.HIGH])))
    mapping = draw(st.sampled_from(["dict", "dict", "dict", "proxy"]))
    plain = (mapping == "dict" and type(counter) in (int, bool)
             and all(type(v) in (int, float, bool) for v in signals.values()))
    if mapping == "proxy":
        signals = types.MappingProxyType(signals)
    return name, signals, counter, scaling, plain


def _encode_outcome(codec, name, signals, counter, scaling):
    try:
        msg = codec.encode(name, signals, counter, scaling=scaling)
    except FrameError as exc:
        return type(exc), str(exc)
    return "ok", {f: getattr(msg, f) for f in MESSAGE_FIELDS}


@settings(max_examples=1500, deadline=None)
@given(encode_inputs())
def test_encode_matches_cantools_for_valid_and_invalid_input(case):
    name, signals, counter, scaling, plain = case
    before = FAST.handed_over
    fast = _encode_outcome(FAST, name, signals, counter, scaling)
    ref = _encode_outcome(REF, name, signals, counter, scaling)
    # same bytes and the same can.Message in every attribute, or the same error and message
    assert fast == ref
    if ref[0] == "ok" and plain:
        assert FAST.handed_over == before, "a valid plain frame must take the fast path"


@st.composite
def received_frames(draw):
    """Frames as they may arrive: mostly CRC-valid frames of the DBC's ids, some with a wrong
    CRC, DLC, id or flags."""
    spec = REF.spec(draw(st.sampled_from(NAMES)))
    data = bytearray(b"\0" + draw(st.binary(min_size=7, max_size=7)))
    data[0] = e2e_crc(spec.data_id, data)
    frame_id, dlc, flags = spec.frame_id, 8, {}
    for _ in range(draw(st.integers(0, 1))):
        what = draw(st.sampled_from(["crc", "short", "long", "id", "extended", "remote", "fd"]))
        if what == "crc":
            data[0] ^= draw(st.integers(1, 255))
        elif what == "short":
            data = data[:draw(st.integers(0, 7))]
            dlc = draw(st.sampled_from([8, len(data)]))
        elif what == "long":
            data += b"\0" * draw(st.integers(1, 56))
            dlc = draw(st.sampled_from([8, len(data)]))
        elif what == "id":
            frame_id = draw(st.integers(0, 0x7FF))
        else:
            flags[what] = True
    return can.Message(arbitration_id=frame_id, dlc=dlc, data=data, is_extended_id="extended" in flags,
                       is_remote_frame="remote" in flags, is_fd="fd" in flags)


def _decode_outcome(codec, msg, scaling):
    try:
        d = codec.decode(msg, scaling=scaling)
    except FrameError as exc:
        return type(exc), str(exc)
    return "ok", (d.name, d.frame_id, d.counter, type(d.counter)), _typed(d.signals)


@settings(max_examples=800, deadline=None)
@given(received_frames(), st.booleans())
def test_decode_matches_cantools_for_valid_and_invalid_frames(msg, scaling):
    before = FAST.handed_over
    fast, ref = _decode_outcome(FAST, msg, scaling), _decode_outcome(REF, msg, scaling)
    assert fast == ref
    if ref[0] == "ok":
        assert FAST.handed_over == before, "a valid frame must take the fast path"


def test_every_signal_of_every_message_takes_odd_values_like_cantools():
    # the random test reaches a given signal only now and then; here each signal of the DBC
    # gets each kind of odd value once, the other signals valid
    for name in NAMES:
        spec = REF.spec(name)
        for scaling in (False, True):
            base = {s.name: (s.raw_min if not scaling else s.minimum if s.integer else (s.minimum + s.maximum) / 2)
                    for s in spec.signals}
            for s in spec.signals:
                lo, hi = (s.minimum, s.maximum) if scaling else (s.raw_min, s.raw_max)
                for odd in (True, Level.HIGH, 1.0, float(lo), float(hi), 0.5, -0.0, math.nan, math.inf, None, "1",
                            lo, hi, lo - 1, hi + 1, math.floor(lo) - 1, math.ceil(hi) + 1):
                    signals = {**base, s.name: odd}
                    fast = _encode_outcome(FAST, name, signals, 3, scaling)
                    assert fast == _encode_outcome(REF, name, signals, 3, scaling), (name, s.name, odd, scaling)
