"""The loop's side of the live view (docs/live.md): one display sample every EVERY_TICKS control
periods into the live server's shared-memory ring (hil.live.ring), never waiting for it.

    feed = LiveFeed(channel, session)    # channel: hil.live.server.LiveServer.session(name)
    session.live = feed                  # the session calls feed.tick(k, fault) after each firmware tick
    ...
    feed.finish()                        # the session's last sample (running 0)

Per tick the feed ORs the fault word into the pending one and compares the tick index; every
EVERY_TICKS-th tick (50 Hz of control time) it packs one sample, a few microseconds: the ADC
counts the tick read converted with the firmware's own calibration constants (what the
controller measured, not the plant's truth, so the same view works against the rig), the force
command, the digipot code, the MOSFET gates, the energy-manager state, the fault word (OR-ed
over the ticks since the last sample, so a fault of one tick is not lost by the decimation)
and the link counters. A full ring refuses the sample and counts it (`dropped`): the viewer
loses a display sample, the loop loses nothing.
"""

from __future__ import annotations

from firmware_py import constants as fw_constants
from firmware_py.hal import ADC_DEFLECTION, ADC_SPRUNG_ACC, ADC_SUPERCAP_V, ADC_UNSPRUNG_ACC

EVERY_TICKS = 20  # 1 kHz control -> 50 Hz display samples


class LiveFeed:
    def __init__(self, channel, session, every: int = EVERY_TICKS) -> None:
        if every < 1:
            raise ValueError(f"every {every}: at least 1 tick")
        self.channel = channel
        self.session = session
        self.every = int(every)
        constants = getattr(session.controller, "constants", fw_constants)
        zero, gain = constants.ADC_ZERO_COUNT, constants.ADC_UNIT_PER_COUNT
        self._conv = tuple((i, float(zero[i]), float(gain[i]))
                           for i in (ADC_SPRUNG_ACC, ADC_UNSPRUNG_ACC, ADC_DEFLECTION, ADC_SUPERCAP_V))
        self._next = 0
        self._fault = 0
        self.published = 0
        self.refused = 0

    def tick(self, k: int, fault: int) -> None:
        """After the firmware's tick k (its fault word `fault`): a sample when one is due."""
        self._fault |= fault
        if k >= self._next:
            self._next = k + self.every
            self._put(k, fault, 1)

    def finish(self) -> None:
        """The session's last sample (running 0), then tell the server the session ended."""
        s = self.session
        self._put(max(s.tick_index - 1, 0), int(s.controller.fault), 0)
        self.channel.ended()

    def _put(self, k: int, fault: int, running: int) -> None:
        s = self.session
        hal = s.hal
        counts = hal.counts
        (i0, z0, g0), (i1, z1, g1), (i2, z2, g2), (i3, z3, g3) = self._conv
        link = s.transport.stats
        stats = s.stats
        overruns = getattr(s, "overruns", 0) + getattr(s, "skipped", 0)
        ctl = s.controller
        ch = self.channel
        ok = ch.ring.put(k, link.tx_frames, link.rx_frames,
                         (counts[i0] - z0) * g0, (counts[i1] - z1) * g1, (counts[i2] - z2) * g2,
                         float(ctl.force_cmd_n), (counts[i3] - z3) * g3,
                         ch.index, stats.e2e_errors, stats.reply_timeouts, overruns, stats.frame_errors,
                         self._fault & 0xFFFF, fault & 0xFFFF, hal.digipot_code, hal.gate_a, hal.gate_b,
                         int(ctl.em_state), running, ch.label_bytes)
        self._fault = 0
        if ok:
            self.published += 1
        else:
            self.refused += 1
