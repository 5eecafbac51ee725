"""The plant side's emulation of a serial CAN adapter speaking SLCAN (LAWICEL ASCII).

The controller opens `can.Bus(interface="slcan", channel="socket://127.0.0.1:PORT")`, the
same python-can code path as a USB-CAN adapter on the bench. What python-can 4.6's
`slcanBus` sends, and what this emulation answers (every command ends with CR):

| python-can sends | when | answer |
| --- | --- | --- |
| `C` | before a bitrate change, and in `shutdown()` | CR (channel closed) |
| `S0`..`S8` (`S8` = 1 Mbit/s), then an empty command (no data bitrate) | `bitrate=` given |
| | | CR; BEL if the channel is open |
| `sXXYY` | `timing=` given | CR; BEL if open |
| `O` / `L` | open (normal / listen-only) | CR |
| `tIIILDD..` / `TIIIIIIIILDD..` / `r`/`R` | `send()` | `z` CR / `Z` CR (LAWICEL with auto poll on; |
| | | `ack_transmit=False`: CR, auto poll off); BEL if closed |
| `V`, `N` | `get_version()`, `get_serial_number()` | `V1013` CR, `NEHA0` CR |

python-can does not wait for any of these answers: its receive path reads byte by byte up to
CR or BEL and ignores lines that are not frames, so the answers only keep the byte stream
honest. A malformed line (bad hex, wrong length for its DLC, unknown command, a line longer
than any valid command) is answered with BEL, counted in `stats.errors["slcan_malformed"]`
and skipped: it never ends the server. Frames go to the controller as `tIIILDD..` CR.
Also answered: `F` (status flags, `F00`), `Z0`/`Z1` (timestamps), `M`/`m` (acceptance
filter), `X`, `W`, `Q`, `U` (CR).
"""

from __future__ import annotations

import re
import time

import can

from hil.transport import ByteStream, StreamEndpoint

OK = b"\r"
BELL = b"\a"
MAX_LINE = 64  # the longest valid command, an extended 8-byte frame, is 26 characters

_BITRATE_CODES = {b"S0": 10_000, b"S1": 20_000, b"S2": 50_000, b"S3": 100_000, b"S4": 125_000,
                  b"S5": 250_000, b"S6": 500_000, b"S7": 750_000, b"S8": 1_000_000, b"S9": 83_300}
_HEX = re.compile(rb"[0-9A-Fa-f]*")  # fullmatch: one C call per field instead of a loop per digit


class SlcanEndpoint(StreamEndpoint):
    """One connected SLCAN client (the controller's python-can slcan bus)."""

    kind = "slcan-endpoint"

    def __init__(self, stream: ByteStream, *, ack_transmit: bool = True) -> None:
        super().__init__(stream)
        self.ack_transmit = ack_transmit
        self.is_open = False
        self.listen_only = False
        self.bitrate: int | None = None
        self.commands: dict[str, int] = {}  # non-frame commands seen, for the report
        self._line = bytearray()

    # -- receive: bytes -> lines -> frames or commands ------------------------------------
    def _feed(self, chunk: bytes) -> None:
        # answers are not written here: they go out with the next frame this side sends or
        # before it next blocks (StreamEndpoint), so a command frame and its z CR reach the
        # client in one write with the sensor frame it triggers
        line = self._line
        replies = self._out
        start = 0
        while True:
            end = chunk.find(b"\r", start)
            if end < 0:
                line += chunk[start:]
                if len(line) > MAX_LINE:
                    self._malformed(bytes(line[:MAX_LINE]), "line longer than any SLCAN command", replies)
                    line.clear()
                break
            if line:
                line += chunk[start:end]
                cmd = bytes(line)
                line.clear()
            else:
                cmd = chunk[start:end]
            start = end + 1
            self._command(cmd, replies)

    def _malformed(self, cmd: bytes, why: str, replies: bytearray) -> None:
        self.stats.count_error("slcan_malformed", f"{cmd[:40]!r}: {why}")
        replies += BELL

    def _command(self, cmd: bytes, replies: bytearray) -> None:
        if len(cmd) > MAX_LINE:
            self._malformed(cmd, "line longer than any SLCAN command", replies)
            return
        head = cmd[:1]
        if head in (b"t", b"T", b"r", b"R"):
            self._frame(cmd, replies)
            return
        name = cmd[:1].decode("ascii", "replace") or "<empty>"
        self.commands[name] = self.commands.get(name, 0) + 1
        if not cmd:  # python-can's empty data-bitrate command
            replies += OK
        elif cmd in _BITRATE_CODES or (head == b"s" and len(cmd) == 5 and _is_hex(cmd[1:])):
            if self.is_open:
                self._malformed(cmd, "bitrate change while the channel is open", replies)
                return
            self.bitrate = _BITRATE_CODES.get(cmd)
            replies += OK
        elif cmd in (b"O", b"L"):
            self.is_open, self.listen_only = True, cmd == b"L"
            replies += OK
        elif cmd == b"C":
            self.is_open = False
            replies += OK
        elif cmd == b"V":
            replies += b"V1013\r"
        elif cmd == b"v":
            replies += b"v1013\r"
        elif cmd == b"N":
            replies += b"NEHA0\r"
        elif cmd == b"F":
            replies += b"F00\r"
        elif cmd in (b"Z0", b"Z1") or (head in (b"M", b"m") and len(cmd) == 9 and _is_hex(cmd[1:])) \
                or cmd in (b"X0", b"X1", b"W0", b"W1", b"Q0", b"Q1", b"Q2", b"U0", b"U1"):
            replies += OK
        else:
            self._malformed(cmd, "unknown SLCAN command", replies)

    def _frame(self, cmd: bytes, replies: bytearray) -> None:
        head = cmd[0]
        extended = head in (0x54, 0x52)  # T, R
        remote = head in (0x72, 0x52)  # r, R
        id_len = 8 if extended else 3
        if len(cmd) < 2 + id_len:
            self._malformed(cmd, "frame line too short for id and DLC", replies)
            return
        id_txt, dlc_chr = cmd[1:1 + id_len], cmd[1 + id_len]
        if not _is_hex(id_txt) or not 0x30 <= dlc_chr <= 0x38:
            self._malformed(cmd, "bad id or DLC", replies)
            return
        dlc = dlc_chr - 0x30
        data_txt = cmd[2 + id_len:]
        data = None
        if len(data_txt) == (0 if remote else 2 * dlc):
            try:
                # fromhex skips whitespace: a line with spaces decodes short and fails below
                data = bytes.fromhex(data_txt.decode("ascii"))
            except (ValueError, UnicodeDecodeError):
                data = None
        if data is None or len(data) * 2 != len(data_txt):
            self._malformed(cmd, f"DLC {dlc} needs {0 if remote else 2 * dlc} hex digits, got "
                                 f"{data_txt[:20]!r}", replies)
            return
        ident = int(id_txt, 16)
        if ident > (0x1FFF_FFFF if extended else 0x7FF):
            self._malformed(cmd, f"id 0x{ident:X} out of range", replies)
            return
        if not self.is_open or self.listen_only:
            self._malformed(cmd, "transmit while the channel is closed or listen-only", replies)
            return
        self.frames.append(can.Message(
            timestamp=time.time(), arbitration_id=ident, is_extended_id=extended, is_remote_frame=remote,
            dlc=dlc, data=None if remote else data))
        # LAWICEL: with auto poll enabled a transmit is acknowledged with z CR (Z CR for an
        # extended frame), with it disabled with a bare CR
        if self.ack_transmit:
            replies += b"Z\r" if extended else b"z\r"
        else:
            replies += OK

    # -- send: frame -> line -------------------------------------------------------------
    def _encode(self, msg: can.Message) -> bytes:
        if msg.is_extended_id:
            line = b"T%08X%d" % (msg.arbitration_id, msg.dlc)
        else:
            line = b"t%03X%d" % (msg.arbitration_id, msg.dlc)
        return line + msg.data.hex().upper().encode("ascii") + OK

    def send_raw(self, data: bytes) -> None:
        """Bytes as they are (tests and fault injection: a garbage line towards the client)."""
        self._out += data
        self._flush()


def _is_hex(text: bytes) -> bool:
    return _HEX.fullmatch(text) is not None
