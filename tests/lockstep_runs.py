"""One lockstep session against a spawned plant process, as the end-to-end tests run it: the
plant process (tests/hil/conftest.py's `plants` fixture) on port 0, the firmware in this
process, both frame logs kept."""

from __future__ import annotations

from firmware_py.controller import Controller
from hil.controller.session import LockstepSession
from hil.transport import TransportConfig, open_transport
from hil.wire.log import FrameLog


def run_lockstep(plants, tmp_path, tag: str, *, seed: int, ticks: int, transport: str = "slcan",
                 plant_args=("--duration", "5")):
    """(session, plant process, controller log path, plant log path) of `ticks` lockstep ticks."""
    plant_log = tmp_path / f"{tag}-plant.blf"
    proc = plants("--transport", transport, "--port", "0", "--seed", str(seed), "--log", str(plant_log),
                  *plant_args)
    link = open_transport(TransportConfig(kind=transport, channel=proc.channel_for(transport)))
    log = FrameLog(tmp_path / f"{tag}-ctrl.blf")
    session = LockstepSession(link, Controller(), log=log)
    try:
        session.start(seed=seed)
        session.run(ticks)
        session.stop()
    finally:
        link.close()
        log.close()
    assert proc.stop(10.0) == 0
    return session, proc, log.path, plant_log
