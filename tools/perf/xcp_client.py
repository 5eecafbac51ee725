"""The XCP master of the real-time benchmark (tools.perf.sessions): `python -m tools.perf.xcp_client
PORT` connects pyxcp over TCP to the slave on 127.0.0.1:PORT, sets up one DAQ list of eight
signals on the 1 ms event (timestamps on) and starts it, prints `STARTED`; on a line `STOP` on
its standard input (`STOP N`: once N samples arrived, at most 10 s later) it stops DAQ,
disconnects and prints `SAMPLES N` (the samples it decoded).
Its own process, as a measurement tool is: the loop pays only what the slave costs it."""

from __future__ import annotations

import logging
import sys
import threading

SIGNALS = (("TickIndex", "U32"), ("AdcSprungAcc", "U16"), ("AdcUnsprungAcc", "U16"), ("AdcDeflection", "U16"),
           ("AdcSupercapV", "U16"), ("DigipotCode", "U8"), ("EmState", "U8"), ("ForceCmd", "F32"))


def main(argv: list[str] | None = None) -> int:
    from pyxcp import Master
    from pyxcp.config import create_application_from_config, set_application
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    from hil.xcp.ecu import eha_map

    port = int((sys.argv[1:] if argv is None else argv)[0])
    amap, _ = eha_map()
    cv = threading.Condition()
    count = [0]

    class Counter(DaqOnlinePolicy):
        def initialize(self) -> None:
            pass

        def finalize(self) -> None:
            pass

        def on_daq_list(self, daq_list, timestamp0, timestamp1, payload) -> None:
            with cv:
                count[0] += 1
                cv.notify_all()

    daq = Counter([DaqList(name="tick", event_num=0, stim=False, enable_timestamps=True, priority=0, prescaler=1,
                           measurements=[(n, amap.address_of(n), 0, t) for n, t in SIGNALS])],
                  logger=logging.getLogger("tools.perf.xcp_client"))
    daq.pid_off = False
    app = create_application_from_config({"Transport": {"Eth": {"host": "127.0.0.1", "port": port,
                                                                "protocol": "TCP", "ipv6": False}}},
                                         log_level=logging.WARNING)
    set_application(app)
    with Master("eth", config=app, policy=daq) as x:
        x.connect()
        daq.setup()
        daq.start()
        print("STARTED", flush=True)
        for line in sys.stdin:
            words = line.split()
            if words[:1] == ["STOP"]:
                want = int(words[1]) if len(words) > 1 else 0
                with cv:
                    cv.wait_for(lambda want=want: count[0] >= want, 10.0)
                break
        daq.stop()
        x.disconnect()
    print(f"SAMPLES {count[0]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
