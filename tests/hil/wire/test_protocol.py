"""The protocol values are named once (hil.wire.protocol) and are the DBC's value tables."""

import cantools

from hil.wire import protocol as P
from hil.wire.codec import DBC_PATH


def _choices(message: str, signal: str) -> dict[int, str]:
    db = cantools.database.load_file(DBC_PATH)
    return {int(k): str(v) for k, v in db.get_message_by_name(message).get_signal_by_name(signal).choices.items()}


def test_command_mode_and_ack_values_are_the_dbc_value_tables():
    assert _choices("HIL_CTRL", "Command") == {P.CMD_NONE: "none", P.CMD_RESET: "reset", P.CMD_START: "start",
                                               P.CMD_STOP: "stop"}
    assert _choices("HIL_CTRL", "Mode") == {P.MODE_LOCKSTEP: "lockstep", P.MODE_REALTIME: "realtime"}
    assert _choices("HIL_ACK", "AckResult") == {P.ACK_DONE: "done", P.ACK_REFUSED: "refused"}
    assert _choices("HIL_HELLO_ACK", "HelloResult") == {P.HELLO_MATCH: "match", P.HELLO_MISMATCH: "mismatch"}


def test_the_wire_period_is_the_command_frames_cycle_time_and_the_firmwares_period():
    from firmware_py import constants

    cycle_ms = cantools.database.load_file(DBC_PATH).get_message_by_name("EHA_CMD").cycle_time
    assert P.CONTROL_PERIOD_S * 1000.0 == cycle_ms == 1
    assert P.CONTROL_PERIOD_S == constants.CONTROL_PERIOD_S


def test_no_other_module_types_the_values_in():
    import re
    from pathlib import Path
    hil = Path(P.__file__).resolve().parents[1]
    pattern = re.compile(r"^[ \t]*(CMD_[A-Z]+|MODE_[A-Z]+|ACK_[A-Z]+|HELLO_[A-Z]+)([ \t]*,[ \t]*\w+)*[ \t]*=", re.M)
    typed = [f"{p.relative_to(hil)}" for p in hil.rglob("*.py")
             if p.name != "protocol.py" and pattern.search(p.read_text(encoding="utf-8"))]
    assert typed == []
