"""The real XCP master of the tests: pyxcp (from the lock) over TCP or CAN, configured in code.

    with master(port) as x:               # a connected pyxcp Master, XCP on TCP
        x.shortUpload(4, address)
    with can_master(port) as x:           # XCP on CAN: a third node on the plant process's bus,
        ...                               # over python-can's socketcand interface
    rec = DaqCollector(daq_lists)          # pyxcp's own DAQ decoder, the samples kept in memory
"""

from __future__ import annotations

import contextlib
import logging
import threading

import can
from pyxcp import Master
from pyxcp.config import create_application_from_config, set_application
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.types import XcpResponseError

__all__ = ["DaqCollector", "DaqList", "XcpResponseError", "can_master", "error_code", "master"]

QUIET = logging.WARNING


@contextlib.contextmanager
def master(port: int, host: str = "127.0.0.1", policy=None):
    app = create_application_from_config({"Transport": {"Eth": {"host": host, "port": port, "protocol": "TCP",
                                                                "ipv6": False, "tcp_nodelay": True}},
                                          # an error packet is raised as XcpResponseError, not retried
                                          "General": {"disable_error_handling": True}}, log_level=QUIET)
    app.transport.timeout = 5.0
    set_application(app)
    with Master("eth", config=app, policy=policy) as x:
        x.connect()
        try:
            yield x
        finally:
            with contextlib.suppress(Exception):
                x.disconnect()


@contextlib.contextmanager
def can_master(port: int, ids: tuple[int, int] = (0x7F0, 0x7F1), host: str = "127.0.0.1", policy=None,
               disconnect: bool = True):
    """pyxcp's XCP on CAN over a python-can socketcand bus of the test's own (pyxcp's own
    interface lookup would listen for socketcand beacons on the network first). The frames to
    the slave are padded to 8 bytes, as the A2L's MAX_DLC_REQUIRED says. `disconnect=False`:
    the session (and with it the bus) ends first, so no DISCONNECT is sent."""
    bus = can.Bus(interface="socketcand", host=host, port=port, channel="can0", tcp_tune=True)
    try:
        app = create_application_from_config({"Transport": {"CAN": {"interface": "socketcand", "channel": "can0",
                                                                     "can_id_master": ids[0], "can_id_slave": ids[1],
                                                                     "max_dlc_required": True}},
                                              "General": {"disable_error_handling": True}}, log_level=QUIET)
        app.transport.timeout = 5.0
        set_application(app)
        with Master("can", config=app, policy=policy, transport_layer_interface=bus) as x:
            x.connect()
            try:
                yield x
            finally:
                if disconnect:
                    with contextlib.suppress(Exception):
                        x.disconnect()
    finally:
        bus.shutdown()


def error_code(exc: XcpResponseError) -> int:
    """The XCP error code an XcpResponseError carries."""
    code = exc.get_error_code()
    return int(code) if isinstance(code, int) else int(getattr(code, "value", code))


class DaqCollector(DaqOnlinePolicy):
    """Every decoded DAQ sample: (list number, slave timestamp, values), kept in arrival order;
    `wait(n, timeout)` returns once `n` samples of list 0 arrived."""

    def __init__(self, daq_lists) -> None:
        super().__init__(daq_lists, logger=logging.getLogger("tests.xcp.daq"))
        self.pid_off = False  # XCP on TCP: PID_OFF is a CAN option
        self.samples: list[tuple[int, int, int, list]] = []
        self._cv = threading.Condition()

    def initialize(self) -> None:
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, daq_list: int, timestamp0: int, timestamp1: int, payload: list) -> None:
        with self._cv:
            self.samples.append((daq_list, timestamp0, timestamp1, list(payload)))
            self._cv.notify_all()

    def count(self, daq_list: int = 0) -> int:
        return sum(1 for s in self.samples if s[0] == daq_list)

    def wait(self, n: int, timeout: float, daq_list: int = 0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: self.count(daq_list) >= n, timeout)
