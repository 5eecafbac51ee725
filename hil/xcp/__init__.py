"""XCP slave beside the firmware tick (docs/xcp.md): the protocol layer (hil.xcp.slave), the
fixed virtual address map (hil.xcp.memory, hil.xcp.ecu), the calibration pages
(hil.xcp.calibration), XCP on TCP (hil.xcp.tcp), XCP on CAN (hil.xcp.can) and the A2L generated
from the map (hil.xcp.a2l). Standard library only, like the firmware it measures: on CAN the
session that owns the bus turns the slave's packets into frames.

    endpoint = XcpEndpoint.serve("127.0.0.1", 5555)   # before the session
    run_lockstep(run, xcp=endpoint)                    # the session attaches its controller
    endpoint.close()

    endpoint = XcpCanEndpoint.on_bus(0x7F0, 0x7F1)     # XCP on CAN: on the session's own bus
    run_lockstep(run, xcp=endpoint)                    # the session routes the master's frames
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from hil.xcp.a2l import A2L_NAME, a2l_sha256
from hil.xcp.calibration import Binding
from hil.xcp.can import CAN_DAQ_EVENTS, MAX_CTO_CAN, MAX_DTO_CAN, XcpCanServer
from hil.xcp.ecu import eha_map
from hil.xcp.slave import XcpSlave
from hil.xcp.tcp import XcpTcpServer


@dataclass
class XcpEndpoint:
    """The slave and its TCP server, as a command serves them beside a session."""

    slave: XcpSlave
    server: XcpTcpServer

    transport = "tcp"

    @classmethod
    def serve(cls, host: str = "127.0.0.1", port: int = 0, *, binding: Binding | None = None,
              constants=None) -> XcpEndpoint:
        from firmware_py import constants as fw_constants

        amap, pages = eha_map(constants or fw_constants, binding)
        slave = XcpSlave(amap, pages, a2l_name=A2L_NAME, a2l_hash=a2l_sha256(amap, pages))
        return cls(slave, XcpTcpServer(slave, host, port).start())

    @property
    def url(self) -> str:
        return self.server.url

    def record(self) -> dict:
        return {"url": self.url, **self.slave.record(), "connections": self.server.connections,
                "sent_dtos": self.server.sent_dtos}

    def close(self) -> None:
        self.server.close()


def _new_slave(binding: Binding, constants, **kw) -> XcpSlave:
    from firmware_py import constants as fw_constants

    amap, pages = eha_map(constants or fw_constants, binding)
    return XcpSlave(amap, pages, a2l_name=A2L_NAME, a2l_hash=a2l_sha256(amap, pages), **kw)


@dataclass
class XcpCanEndpoint:
    """The slave and its CAN framing, served on the bus of the session it measures (the
    session hands it the master's frames and sends its frames: hil.controller.session)."""

    slave: XcpSlave
    server: XcpCanServer
    # where a master joins the session's bus (the plant process's socketcand port), once known
    bus_url: str | None = None
    # called with bus_url once the session's bus is up (eha demo prints it)
    announce: Callable[[str], None] | None = field(default=None, repr=False)

    transport = "can"

    @classmethod
    def on_bus(cls, master_id: int, slave_id: int, *, binding: Binding | None = None,
               constants=None) -> XcpCanEndpoint:
        slave = _new_slave(binding, constants, max_cto=MAX_CTO_CAN, max_dto=MAX_DTO_CAN, daq_events=CAN_DAQ_EVENTS)
        return cls(slave, XcpCanServer(slave, master_id, slave_id))

    @property
    def ids(self) -> tuple[int, int]:
        return self.server.master_id, self.server.slave_id

    @property
    def url(self) -> str:
        return self.bus_url or f"can:0x{self.server.master_id:X},0x{self.server.slave_id:X}"

    def joined(self, bus_url: str) -> None:
        """The session's bus is up at `bus_url`: say so (announce) once."""
        first = self.bus_url is None
        self.bus_url = bus_url
        if first and self.announce is not None:
            self.announce(bus_url)

    def record(self) -> dict:
        return {"url": self.url, **self.slave.record(), "connections": self.server.connections,
                "sent_dtos": self.server.sent_dtos, "transport": "can", "can": self.server.record()}

    def close(self) -> None:
        self.server.bind(None)
        self.slave.queue.close()
