"""pyserial URL handlers of the HIL harness, plugged in through pyserial's documented
extension point `serial.protocol_handler_packages` (a list of packages searched, in order,
for a `protocol_<scheme>` module by `serial.serial_for_url`).

`register()` puts this package in front of pyserial's own `serial.urlhandler`, so that
`serial_for_url("socket://127.0.0.1:PORT")` (and python-can's `slcan` interface, which opens
its channel with `serial_for_url`) gets `hil.serial_urls.protocol_socket.Serial`, a buffered
socket handler, instead of pyserial's. The URL, python-can's slcan code and the SLCAN bytes on
the wire stay exactly the same; only the receive path stops paying a select() + recv() per
byte. `hil.transport` calls `register()` before it opens a `socket://` channel; a user
opening the bus themselves calls it once before `can.Bus(interface="slcan", ...)`.
`unregister()` restores pyserial's handler (the side-by-side bench uses both).
"""

from __future__ import annotations

import serial

PACKAGE = __name__


def register() -> None:
    """Make `socket://` URLs use the buffered handler of this package (idempotent)."""
    handlers = serial.protocol_handler_packages
    if not handlers or handlers[0] != PACKAGE:
        if PACKAGE in handlers:
            handlers.remove(PACKAGE)
        handlers.insert(0, PACKAGE)


def unregister() -> None:
    """Back to pyserial's own handlers."""
    handlers = serial.protocol_handler_packages
    while PACKAGE in handlers:
        handlers.remove(PACKAGE)


def use_buffered(buffered: bool) -> None:
    """Which pyserial handler the next `socket://` open gets: this package's buffered one
    (python-can's slcan reads byte by byte, and pyserial's own handler pays a select() + recv()
    per byte) or pyserial's own (`buffered=False`, for comparison)."""
    if buffered:
        register()
    else:
        unregister()


def registered() -> bool:
    return bool(serial.protocol_handler_packages) and serial.protocol_handler_packages[0] == PACKAGE
