"""XCP slave beside the firmware tick (docs/xcp.md): the protocol layer (hil.xcp.slave), the
fixed virtual address map (hil.xcp.memory, hil.xcp.ecu), the calibration pages
(hil.xcp.calibration), XCP on TCP (hil.xcp.tcp) and the A2L generated from the map
(hil.xcp.a2l). Standard library only, like the firmware it measures.

    endpoint = XcpEndpoint.serve("127.0.0.1", 5555)   # before the session
    run_lockstep(run, xcp=endpoint)                    # the session attaches its controller
    endpoint.close()
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.xcp.a2l import A2L_NAME, a2l_sha256
from hil.xcp.calibration import Binding
from hil.xcp.ecu import eha_map
from hil.xcp.slave import XcpSlave
from hil.xcp.tcp import XcpTcpServer


@dataclass
class XcpEndpoint:
    """The slave and its TCP server, as a command serves them beside a session."""

    slave: XcpSlave
    server: XcpTcpServer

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
