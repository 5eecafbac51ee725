"""The message codec of the HIL wire: DBC layout (cantools) plus E2E protection.

`hil/eha.dbc` is the single source of the layout. This module owns

* the E2E protection of every frame (hil.wire.e2e: the CRC-8, the alive counter and the
  receiver's check) applied on encode and checked on decode;
* strict encoding: every signal of the message must be given, each inside its DBC range and,
  for unscaled integer signals, an integer. A violation raises `SignalRangeError` naming the
  message and the signal; nothing is clamped or rounded behind the caller's back;
* strict decoding: an unknown id, a DLC other than the DBC length, an extended id, a CRC
  mismatch or a decoded value outside its DBC range raises a `FrameError` naming the frame;
Speed: encode and decode run on both ends of every lockstep round trip (a 200 us budget), so
each has two paths. The *fast path* works from per-message plans compiled at load (flat
tuples of start bit, mask, ranges, conversion constants; the CRC register after the data ID
precomputed; the alive counter packed into the same integer as the signals) and takes only
input that the *checked path* would accept: a plain dict with exactly the payload signals,
values of the exact types int, float or bool, in range; received frames that are classic,
known, 8 bytes, CRC-valid, counter <= 14, in range. Everything else (errors, int or float
subclasses, other mappings, messages the layout compiler refuses, `compiled=False`) goes the
checked path (`_encode_checked`, `_decode_checked`), which spells every check out and raises
the errors, so the fast path adds no behaviour of its own: the same bytes, values, types and
exceptions (tests/hil/wire/test_codec_compiled.py holds both against cantools).

The frame set (ids, rates, directions) is documented in the DBC comments.

XCP on CAN shares the bus (docs/xcp.md#xcp-on-can): the DBC's network attributes
`XcpCanIdMaster` and `XcpCanIdSlave` (defaults 0x7F0 and 0x7F1 where a DBC has none) name its
identifiers, `xcp_can_ids`. Their frames carry no E2E protection and are no message of the DBC:
`is_xcp(frame)` tells a receiver to pass them on (to the slave, or past the plant) instead of
counting them as unknown frames; `decode` still refuses them.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import can
import cantools
from cantools.database.conversion import IdentityConversion, LinearConversion
from cantools.database.errors import Error as CantoolsError

from eha_common.canids import parse_can_ids  # noqa: F401 - re-exported for the plant's flags
from eha_common.errors import InputError
from hil.wire.e2e import _CRC8_TABLE, COUNTER_MODULO, CRC8_INIT, e2e_crc

DBC_PATH = Path(__file__).resolve().parents[1] / "eha.dbc"  # hil/eha.dbc: its path is a contract


DEFAULT_XCP_CAN_IDS = (0x7F0, 0x7F1)  # (master -> slave, slave -> master) where the DBC names none
XCP_ID_ATTRIBUTES = ("XcpCanIdMaster", "XcpCanIdSlave")


class FrameError(InputError):
    """A frame that cannot be encoded or decoded; the message names the frame."""


class UnknownFrameError(FrameError):
    pass


class FrameLengthError(FrameError):
    pass


class FrameCrcError(FrameError):
    pass


class SignalRangeError(FrameError):
    pass


_Message = can.Message
_new_object = object.__new__
# can.Message's leading parameters, passed positionally by the encode fast path
_MESSAGE_ARGS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                 "dlc", "data")
if tuple(inspect.signature(can.Message).parameters)[:len(_MESSAGE_ARGS)] != _MESSAGE_ARGS:
    raise ImportError(f"python-can {can.__version__}: can.Message's parameters are not {_MESSAGE_ARGS}")


@dataclass(frozen=True)
class _SignalSpec:
    name: str
    minimum: float
    maximum: float
    integer: bool  # unscaled integer signal: the value must be an int
    raw_min: int
    raw_max: int
    scale: float
    offset: float


@dataclass(frozen=True)
class MessageSpec:
    """What the codec needs of one DBC message (read once at load)."""

    name: str
    frame_id: int
    length: int
    cycle_time_ms: int  # 0 = event-driven
    data_id: int
    crc_signal: str
    counter_signal: str
    signals: tuple[_SignalSpec, ...]  # payload signals, without CRC and counter
    senders: tuple[str, ...]

    @functools.cached_property
    def signal_names(self) -> frozenset[str]:
        return frozenset(s.name for s in self.signals)


@dataclass(frozen=True)
class DecodedFrame:
    name: str
    frame_id: int
    counter: int
    signals: dict[str, float]


class FrameCodec:
    """Encode/decode the frames of one DBC file, with E2E protection.

    Parameters
    ----------
    dbc_path : str or Path
        The DBC (default hil/eha.dbc). Every message needs the E2E signals `<MSG>_CRC` (byte
        0) and `<MSG>_Counter` (byte 1, bits 0..3) and the attribute `E2EDataID`.
    compiled : bool
        False: pack and unpack every frame through cantools (the reference the compiled
        layouts are tested against); True: cantools' layout compiled into shifts and masks
        where a message allows it (little-endian integer signals that fit their bits).
    xcp_can_ids : (int, int) or None
        XCP on CAN's (master, slave) identifiers, which receivers pass on instead of counting
        them as unknown frames; None: the DBC's network attributes XcpCanIdMaster and
        XcpCanIdSlave, else 0x7F0 and 0x7F1.

    Raises
    ------
    InputError
        The DBC cannot be read, or a message lacks the E2E layout, or the XCP identifiers are
        not two distinct 11-bit identifiers outside the DBC's messages; the message names the
        file and the message.
    """

    def __init__(self, dbc_path: str | Path = DBC_PATH, *, compiled: bool = True,
                 xcp_can_ids: tuple[int, int] | None = None) -> None:
        self.dbc_path = Path(dbc_path)
        # the identity of the layout both ends must share: HIL_HELLO carries it at start
        try:
            self.dbc_hash = hashlib.sha256(self.dbc_path.read_bytes()).hexdigest()[:8]
        except OSError as exc:
            raise InputError(f"{self.dbc_path}: cannot load the DBC: {exc}") from exc
        try:
            self.db = cantools.database.load_file(str(self.dbc_path), strict=True)
        except (OSError, CantoolsError) as exc:
            raise InputError(f"{self.dbc_path}: cannot load the DBC: {exc}") from exc
        self._by_name: dict[str, MessageSpec] = {}
        self._by_id: dict[int, MessageSpec] = {}
        self._messages: dict[str, cantools.database.can.Message] = {}
        for msg in self.db.messages:
            spec = self._spec_of(msg)
            self._by_name[spec.name] = spec
            self._by_id[spec.frame_id] = spec
            self._messages[spec.name] = msg
        self.xcp_can_ids = self._xcp_ids(xcp_can_ids)
        self._xcp_ids_set = frozenset(self.xcp_can_ids)
        self._layouts: dict[str, tuple[_Field, ...] | None] = {
            m.name: (_compile_layout(m) if compiled else None) for m in self.db.messages}
        # the hot paths' plans, flat tuples (no attribute lookups in the loops); only for
        # compiled messages, the others always take the checked path
        self._encode_plans: dict[str, tuple] = {}
        self._decode_plans: dict[int, tuple] = {}
        for name, layout in self._layouts.items():
            if layout is not None:
                spec = self._by_name[name]
                self._encode_plans[name], self._decode_plans[spec.frame_id] = _plans(spec, layout)

    def _xcp_ids(self, given: tuple[int, int] | None) -> tuple[int, int]:
        """XCP on CAN's (master, slave) identifiers: `given`, else the DBC's network attributes,
        else DEFAULT_XCP_CAN_IDS; InputError when they are not two distinct 11-bit ids outside
        the DBC's messages."""
        if given is None:
            attrs = self.db.dbc.attributes if self.db.dbc is not None else {}
            given = tuple(int(attrs[a].value) if a in attrs else d
                          for a, d in zip(XCP_ID_ATTRIBUTES, DEFAULT_XCP_CAN_IDS))
        ids = tuple(int(i) for i in given)
        where = f"{self.dbc_path}: XCP on CAN identifiers {', '.join(f'0x{i:X}' for i in ids)}"
        if len(ids) != 2 or ids[0] == ids[1] or not all(0 <= i <= 0x7FF for i in ids):
            raise InputError(f"{where}: two distinct 11-bit identifiers (0..0x7FF) expected")
        taken = [f"0x{i:03X} ({self._by_id[i].name})" for i in ids if i in self._by_id]
        if taken:
            raise InputError(f"{where}: {', '.join(taken)} is a message of the DBC")
        return ids  # type: ignore[return-value]

    def is_xcp(self, frame: can.Message) -> bool:
        """Whether `frame` is XCP on CAN traffic (a classic 11-bit frame on one of xcp_can_ids)."""
        return frame.arbitration_id in self._xcp_ids_set and not frame.is_extended_id

    def _spec_of(self, msg) -> MessageSpec:
        crc_name, counter_name = f"{msg.name}_CRC", f"{msg.name}_Counter"
        names = [s.name for s in msg.signals]
        where = f"{self.dbc_path}: message {msg.name}"
        if crc_name not in names or counter_name not in names:
            raise InputError(f"{where}: needs the E2E signals {crc_name} and {counter_name}")
        crc_sig, ctr_sig = msg.get_signal_by_name(crc_name), msg.get_signal_by_name(counter_name)
        if (crc_sig.start, crc_sig.length, ctr_sig.start, ctr_sig.length) != (0, 8, 8, 4):
            raise InputError(f"{where}: E2E profile 1A layout expected (CRC in byte 0, counter in byte 1 bits 0..3)")
        if msg.is_extended_frame or msg.length != 8:
            raise InputError(f"{where}: classic CAN, 11-bit id, 8 bytes expected")
        attrs = msg.dbc.attributes if msg.dbc is not None else {}
        if "E2EDataID" not in attrs:
            raise InputError(f"{where}: attribute E2EDataID missing")
        payload = []
        for s in msg.signals:
            if s.name in (crc_name, counter_name):
                continue
            if s.minimum is None or s.maximum is None:
                raise InputError(f"{where}: signal {s.name} needs a [min|max] range")
            integer = s.scale == 1 and s.offset == 0 and s.is_float is False
            raw_min = round((s.minimum - s.offset) / s.scale)
            raw_max = round((s.maximum - s.offset) / s.scale)
            payload.append(_SignalSpec(s.name, s.minimum, s.maximum, integer, raw_min, raw_max, s.scale, s.offset))
        return MessageSpec(
            name=msg.name,
            frame_id=msg.frame_id,
            length=msg.length,
            cycle_time_ms=int(msg.cycle_time or 0),
            data_id=int(attrs["E2EDataID"].value),
            crc_signal=crc_name,
            counter_signal=counter_name,
            signals=tuple(payload),
            senders=tuple(msg.senders),
        )

    # -- lookup -------------------------------------------------------------------------
    @property
    def specs(self) -> tuple[MessageSpec, ...]:
        return tuple(self._by_name.values())

    def spec(self, name: str) -> MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise UnknownFrameError(f"unknown message {name!r} (DBC {self.dbc_path.name} has "
                                    f"{sorted(self._by_name)})") from None

    def spec_by_id(self, frame_id: int) -> MessageSpec:
        try:
            return self._by_id[frame_id]
        except KeyError:
            raise UnknownFrameError(f"frame id 0x{frame_id:03X} is not in {self.dbc_path.name}") from None

    # -- encode -------------------------------------------------------------------------
    def encode(self, name: str, signals: Mapping[str, float], counter: int, *, scaling: bool = True) -> can.Message:
        """One protected frame.

        Parameters
        ----------
        name : str
            The DBC message name.
        signals : mapping of str to number
            Every payload signal exactly once (not the CRC and counter signals).
        counter : int
            The alive counter, 0..14 (hil.wire.e2e.AliveCounters hands them out).
        scaling : bool
            True: physical values; False: raw integers.

        Returns
        -------
        can.Message
            Classic frame, the DBC's id and length, CRC-8 in byte 0.

        Raises
        ------
        UnknownFrameError
            No message of that name.
        SignalRangeError
            A signal missing, extra, of the wrong type or outside its DBC range (nothing is
            clamped or rounded), or a counter outside 0..14.
        """
        plan = self._encode_plans.get(name)
        # the fast path takes only what the checked path accepts (a plain dict with exactly
        # the payload signals, values of the exact types int/float/bool, in range) and packs it
        # to the same bytes; anything else, errors included, goes the checked path, so the
        # exceptions and their messages are the checked path's own
        if plan is None or signals.__class__ is not dict or len(signals) != plan[2] \
                or not isinstance(counter, int) or not 0 <= counter < COUNTER_MODULO:
            return self._encode_checked(name, signals, counter, scaling)
        word = counter << 8
        try:
            # integer signals first, order does not matter here: each ORs its own bits in
            for sig, start, mask, lo, hi in plan[4] if scaling else plan[3]:
                value = signals[sig]
                if value.__class__ is not int:
                    if value.__class__ is not bool:
                        return self._encode_checked(name, signals, counter, scaling)
                    value = int(value)
                if not lo <= value <= hi:
                    return self._encode_checked(name, signals, counter, scaling)
                word |= (value & mask) << start
            if scaling:
                for sig, start, mask, lo, hi, integer, linear, offset, scale, convert in plan[5]:
                    value = signals[sig]
                    if value.__class__ is not float and value.__class__ is not int:
                        if value.__class__ is not bool:
                            return self._encode_checked(name, signals, counter, scaling)
                        value = int(value)
                    elif integer and value.__class__ is float:
                        return self._encode_checked(name, signals, counter, scaling)
                    if not lo <= value <= hi:  # also refuses NaN
                        return self._encode_checked(name, signals, counter, scaling)
                    # the raw value cantools computes: its own expression for its linear
                    # conversion, the conversion object itself for anything else
                    raw = round((value - offset) / scale) if linear else convert(value)
                    word |= (raw & mask) << start
        except KeyError:  # as many signals as the message has, but other names
            return self._encode_checked(name, signals, counter, scaling)
        data = bytearray(word.to_bytes(8, "little"))
        t = _CRC8_TABLE
        data[0] = t[t[t[t[t[t[t[plan[1] ^ data[1]] ^ data[2]] ^ data[3]] ^ data[4]] ^ data[5]] ^ data[6]] ^ data[7]]
        # positional: python-can matches keywords by name, a fifth of Message.__init__'s
        # cost; the order is checked at import (_MESSAGE_ARGS)
        return _Message(0.0, plan[0], False, False, False, None, 8, data)

    def _encode_checked(self, name: str, signals: Mapping[str, float], counter: int, scaling: bool) -> can.Message:
        """encode() with every check spelled out, packing through the compiled layout or
        cantools: the reference the fast path is held to, and the path of every error."""
        spec = self.spec(name)
        if not isinstance(counter, int) or not 0 <= counter < COUNTER_MODULO:
            raise SignalRangeError(f"message {name}: alive counter must be an int 0..{COUNTER_MODULO - 1}, got "
                                   f"{counter!r}")
        if signals.keys() != spec.signal_names:
            expected = spec.signal_names
            missing, extra = expected - set(signals), set(signals) - expected
            raise SignalRangeError(f"message {name}: missing signals {sorted(missing)}, unknown signals "
                                   f"{sorted(extra)}")
        msg = self._messages[name]
        data = {spec.crc_signal: 0, spec.counter_signal: counter}
        for s in spec.signals:
            try:
                value = signals[s.name]
            except KeyError:
                raise SignalRangeError(f"message {name}: signal {s.name} missing") from None
            if isinstance(value, bool):
                value = int(value)
            if s.integer or not scaling:
                if not isinstance(value, int):
                    raise SignalRangeError(f"message {name}: signal {s.name} must be an integer, got {value!r}")
            elif not isinstance(value, (int, float)) or value != value:
                raise SignalRangeError(f"message {name}: signal {s.name} must be a number, got {value!r}")
            lo, hi = (s.minimum, s.maximum) if scaling else (s.raw_min, s.raw_max)
            if not lo <= value <= hi:
                raise SignalRangeError(
                    f"message {name}: signal {s.name} must be in [{lo}, {hi}], got {value!r}")
            data[s.name] = value
        layout = self._layouts[name]
        if layout is None:
            payload = bytearray(msg.encode(data, scaling=scaling, strict=False))
        else:
            word = 0
            for f in layout:
                value = data[f.name]
                # the same raw value cantools computes (its own conversion object)
                raw = f.conversion.numeric_scaled_to_raw(value) if scaling else round(value)
                word |= (raw & f.mask) << f.start
            payload = bytearray(word.to_bytes(8, "little"))
        payload[0] = e2e_crc(spec.data_id, payload)
        return can.Message(arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length, data=payload)

    # -- decode -------------------------------------------------------------------------
    def check_frame(self, frame: can.Message) -> MessageSpec:
        """The spec of a received frame after the stateless checks (id, DLC, CRC)."""
        if frame.is_extended_id or frame.is_remote_frame or frame.is_fd:
            raise UnknownFrameError(f"frame id 0x{frame.arbitration_id:X}: only classic 11-bit data frames are in the "
                                    f"DBC")
        spec = self.spec_by_id(frame.arbitration_id)
        data = frame.data
        if frame.dlc != spec.length or len(data) != spec.length:
            raise FrameLengthError(f"frame {spec.name} (0x{spec.frame_id:03X}): DLC {spec.length} expected, "
                                   f"got {frame.dlc} ({len(data)} bytes)")
        crc = e2e_crc(spec.data_id, data)
        if crc != data[0]:
            raise FrameCrcError(f"frame {spec.name} (0x{spec.frame_id:03X}): CRC-8 0x{crc:02X} expected, "
                                f"got 0x{data[0]:02X}")
        return spec

    def decode(self, frame: can.Message, *, scaling: bool = True) -> DecodedFrame:
        """One received frame, checked.

        Parameters
        ----------
        frame : can.Message
            The frame as received.
        scaling : bool
            True: physical values; False: raw integers.

        Returns
        -------
        DecodedFrame
            The message name, id, alive counter and signal values.

        Raises
        ------
        UnknownFrameError
            An id the DBC does not have, or an extended id.
        FrameLengthError
            A DLC other than the DBC's length.
        FrameCrcError
            The CRC-8 does not match (the counter is not judged: see hil.wire.e2e).
        SignalRangeError
            A decoded value outside its DBC range, or the counter 15.
        """
        plan = self._decode_plans.get(frame.arbitration_id)
        # as in encode: the fast path decodes what the checked path would decode, to the same
        # values; any frame it would refuse goes the checked path, which raises
        if plan is None or frame.is_extended_id or frame.is_remote_frame or frame.is_fd:
            return self._decode_checked(frame, scaling)
        data = frame.data
        if frame.dlc != 8 or len(data) != 8:
            return self._decode_checked(frame, scaling)
        t = _CRC8_TABLE
        crc = t[t[t[t[t[t[t[plan[2] ^ data[1]] ^ data[2]] ^ data[3]] ^ data[4]] ^ data[5]] ^ data[6]] ^ data[7]]
        if crc != data[0] or data[1] & 0x0F >= COUNTER_MODULO:
            return self._decode_checked(frame, scaling)
        word = int.from_bytes(data, "little")
        values = {}
        for sig, start, mask in plan[3]:  # every payload signal, in cantools' order
            values[sig] = (word >> start) & mask
        # then only the signals that need more (sign, range check, scaling); assigning an
        # existing key keeps the dict's order
        for sig, sign, modulus, checked, lo, hi, scaled, scale, offset in plan[5] if scaling else plan[4]:
            raw = values[sig]
            if raw & sign:
                raw -= modulus
            if checked and not lo <= raw <= hi:
                return self._decode_checked(frame, scaling)
            values[sig] = raw * scale + offset if scaled else raw
        # a frozen dataclass's __init__ sets each field through object.__setattr__ (0.5 us
        # more than filling the instance's __dict__ directly, which gives the same object)
        out = _new_object(DecodedFrame)
        d = out.__dict__
        d["name"] = plan[0]
        d["frame_id"] = plan[1]
        d["counter"] = data[1] & 0x0F
        d["signals"] = values
        return out

    def _decode_checked(self, frame: can.Message, scaling: bool) -> DecodedFrame:
        """decode() with every check spelled out (compiled layout or cantools): the reference
        the fast path is held to, and the path of every error."""
        spec = self.check_frame(frame)
        msg = self._messages[spec.name]
        layout = self._layouts[spec.name]
        if layout is None:
            values = msg.decode(bytes(frame.data), decode_choices=False, scaling=False, allow_excess=False)
        else:
            word = int.from_bytes(frame.data, "little")
            values = {}
            for f in layout:
                raw = (word >> f.start) & f.mask
                if raw & f.sign_bit:
                    raw -= f.mask + 1
                values[f.name] = raw
        counter = values.pop(spec.counter_signal)
        del values[spec.crc_signal]
        if counter >= COUNTER_MODULO:
            raise SignalRangeError(f"frame {spec.name}: alive counter {counter} is never sent "
                                   f"(0..{COUNTER_MODULO - 1})")
        for s in spec.signals:
            raw = values[s.name]
            if not s.raw_min <= raw <= s.raw_max:
                raise SignalRangeError(
                    f"frame {spec.name}: signal {s.name} raw {raw} outside [{s.raw_min}, {s.raw_max}]"
                    f" ([{s.minimum}, {s.maximum}] scaled)")
            if scaling and not s.integer:
                values[s.name] = raw * s.scale + s.offset
        return DecodedFrame(spec.name, spec.frame_id, counter, values)


@dataclass(frozen=True)
class _Field:
    """One signal of a compiled layout: raw = (frame as a little-endian int >> start) & mask."""

    name: str
    start: int
    mask: int
    sign_bit: int  # 0 for unsigned signals
    conversion: object  # the signal's cantools conversion (scaled -> raw, as cantools does it)


def _compile_layout(msg) -> tuple[_Field, ...] | None:
    """The message's signals as shifts and masks, in cantools' signal order; None when a signal
    is big-endian or a float, or when its DBC range does not fit its bits (then cantools packs)."""
    fields = []
    for s in msg.signals:
        if s.byte_order != "little_endian" or s.is_float or s.start + s.length > 8 * msg.length:
            return None
        lo_bits = -(1 << (s.length - 1)) if s.is_signed else 0
        hi_bits = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        if s.minimum is not None and s.maximum is not None:
            raw_lo = round((s.minimum - s.offset) / s.scale)
            raw_hi = round((s.maximum - s.offset) / s.scale)
            if not lo_bits <= min(raw_lo, raw_hi) <= max(raw_lo, raw_hi) <= hi_bits:
                return None
        fields.append(_Field(s.name, s.start, (1 << s.length) - 1, 1 << (s.length - 1) if s.is_signed else 0,
                             s.conversion))
    return tuple(fields)


def _raw_kind(conversion) -> tuple[bool, bool, float, float]:
    """How cantools turns a scaled value into the raw one: (identity, linear, offset, scale).
    IdentityConversion is round(value), for an int the int itself; LinearConversion is
    round((value - offset) / scale); anything else (named choices, integer scale) calls the
    conversion object, as the checked path does."""
    if type(conversion) is IdentityConversion and not conversion.is_float:
        return True, False, 0, 1
    if type(conversion) is LinearConversion and not conversion.is_float:
        return False, True, conversion.offset, conversion.scale
    return False, False, 0, 1


def _plans(spec: MessageSpec, layout: tuple[_Field, ...]) -> tuple[tuple, tuple]:
    """The encode and decode plans of one compiled message, flat tuples.

    encode: (frame_id, CRC register after the data ID, number of payload signals,
    raw fields, scaled integer fields: both (name, start, mask, min, max) (raw resp. physical
    range), other scaled fields (name, start, mask, min, max, integer, linear, offset, scale,
    conversion)).
    decode: (name, frame_id, CRC register after the data ID, fields (name, start, mask) of
    every payload signal in cantools' order, then the fields that need more when raw resp.
    scaled (name, sign bit, 2**length, range check needed, raw min, raw max, scaled, scale,
    offset)); no range check where the raw range covers every bit pattern of the signal."""
    t = _CRC8_TABLE
    crc_start = t[t[CRC8_INIT ^ (spec.data_id & 0xFF)] ^ (spec.data_id >> 8)]
    fields = {f.name: f for f in layout}
    enc_raw, enc_int, enc_other, dec_all, dec_raw, dec_scaled = [], [], [], [], [], []
    for s in spec.signals:  # payload signals in cantools' order (the decoded dict's order)
        f = fields[s.name]
        enc_raw.append((s.name, f.start, f.mask, s.raw_min, s.raw_max))
        identity, linear, offset, scale = _raw_kind(f.conversion)
        if s.integer and identity:
            enc_int.append((s.name, f.start, f.mask, s.minimum, s.maximum))
        else:
            enc_other.append((s.name, f.start, f.mask, s.minimum, s.maximum, s.integer, linear, offset, scale,
                              f.conversion.numeric_scaled_to_raw))
        dec_all.append((s.name, f.start, f.mask))
        bits_lo, bits_hi = (-f.sign_bit, f.sign_bit - 1) if f.sign_bit else (0, f.mask)
        checked = not (s.raw_min <= bits_lo and bits_hi <= s.raw_max)
        more = (s.name, f.sign_bit, f.mask + 1, checked, s.raw_min, s.raw_max)
        if f.sign_bit or checked:
            dec_raw.append((*more, False, 1, 0))
        if f.sign_bit or checked or not s.integer:
            dec_scaled.append((*more, not s.integer, s.scale, s.offset))
    encode_plan = (spec.frame_id, crc_start, len(spec.signals), tuple(enc_raw), tuple(enc_int), tuple(enc_other))
    decode_plan = (spec.name, spec.frame_id, crc_start, tuple(dec_all), tuple(dec_raw), tuple(dec_scaled))
    return encode_plan, decode_plan


