"""XCP on CAN's identifiers in the codec: read from the DBC's network attributes, checked
against its frames, and let through by both ends instead of counted as unknown frames."""

from __future__ import annotations

import can
import cantools
import pytest

from eha_common.errors import InputError
from hil.wire.codec import DBC_PATH, FrameCodec, UnknownFrameError, parse_can_ids
from hil.xcp.a2l import DEFAULT_CAN_ID_MASTER, DEFAULT_CAN_ID_SLAVE

CODEC = FrameCodec()


def test_the_dbc_states_the_ids_and_the_a2l_agrees():
    attrs = cantools.database.load_file(str(DBC_PATH)).dbc.attributes
    dbc_ids = (attrs["XcpCanIdMaster"].value, attrs["XcpCanIdSlave"].value)
    assert CODEC.xcp_can_ids == dbc_ids
    # the A2L's XCP_ON_CAN defaults (eha a2l --can-id-master/--can-id-slave) are the DBC's
    assert (DEFAULT_CAN_ID_MASTER, DEFAULT_CAN_ID_SLAVE) == dbc_ids
    # above every frame of the wire: the control loop wins arbitration
    assert min(dbc_ids) > max(s.frame_id for s in CODEC.specs)


def test_xcp_frames_are_recognised_and_still_no_dbc_message():
    m, s = CODEC.xcp_can_ids
    for ident in (m, s):
        frame = can.Message(arbitration_id=ident, is_extended_id=False, data=b"\xff\x00")
        assert CODEC.is_xcp(frame)
        with pytest.raises(UnknownFrameError):
            CODEC.decode(frame)
    assert not CODEC.is_xcp(can.Message(arbitration_id=m, is_extended_id=True, data=b"\xff"))
    assert not CODEC.is_xcp(can.Message(arbitration_id=0x555, is_extended_id=False, data=b"\xff"))
    assert not CODEC.is_xcp(CODEC.encode("EHA_CMD", {"DigipotCode": 1, "GateA": 0, "GateB": 0, "EmState": 0,
                                                     "TickIndex": 0}, 0))


def test_other_ids_are_configured_and_checked():
    assert FrameCodec(xcp_can_ids=(0x600, 0x601)).xcp_can_ids == (0x600, 0x601)
    assert FrameCodec(xcp_can_ids=(0x600, 0x601)).is_xcp(can.Message(arbitration_id=0x601, is_extended_id=False))
    with pytest.raises(InputError, match="0x100 \\(EHA_CMD\\) is a message of the DBC"):
        FrameCodec(xcp_can_ids=(0x100, 0x7F1))
    with pytest.raises(InputError, match="two distinct 11-bit"):
        FrameCodec(xcp_can_ids=(0x7F0, 0x7F0))
    with pytest.raises(InputError, match="two distinct 11-bit"):
        FrameCodec(xcp_can_ids=(0x7F0, 0x800))
    assert parse_can_ids("0x7F0, 0x7F1", "--x") == (0x7F0, 0x7F1)
    assert parse_can_ids("2032,2033", "--x") == (0x7F0, 0x7F1)
    for bad in ("0x7F0", "0x7F0,0x7F1,0x7F2", "a,b", "0x7F0,0x7F0", "0x7F0,0x1000"):
        with pytest.raises(InputError, match="--x"):
            parse_can_ids(bad, "--x")


def test_a_dbc_without_the_attributes_takes_the_defaults(tmp_path):
    text = DBC_PATH.read_text()
    text = "\n".join(line for line in text.splitlines() if "XcpCanId" not in line) + "\n"
    other = tmp_path / "old.dbc"
    other.write_text(text)
    assert FrameCodec(other).xcp_can_ids == (0x7F0, 0x7F1)
