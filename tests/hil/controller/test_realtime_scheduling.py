"""What keeps a real-time loop's period: the frame log written only in the loop's slack
(hil.wire.log.FrameLog.hold), and SCHED_FIFO / CPU pinning asked of the kernel (hil.host.rtsched),
granted or refused, and always said in the record. Timing figures belong to `make bench`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil.controller.spawn import PlantProcess
from hil.host.rtsched import RealtimeSched, RtConfigError, apply_realtime, restore
from hil.wire.codec import FrameCodec
from hil.wire.e2e import AliveCounters
from hil.wire.log import FrameLog, LogFormatError, read_log

CODEC = FrameCodec()


def _frames(n: int) -> list[can.Message]:
    ctr = AliveCounters()
    return [CODEC.encode("EHA_CMD", {"DigipotCode": k % 256, "GateA": k % 2, "GateB": 0, "EmState": 1,
                                     "TickIndex": k}, ctr.next("EHA_CMD"), scaling=False) for k in range(n)]


@pytest.mark.parametrize("suffix", ["blf", "asc"])
def test_held_frames_reach_the_file_in_order_on_drain_and_on_close(tmp_path, suffix):
    path = tmp_path / f"f.{suffix}"
    log = FrameLog(path, container_bytes=2048)
    frames = _frames(3000)  # > 2048-byte containers: several deflates happen inside drain()
    log.tx(frames[0])
    log.hold()
    for m in frames[1:1500]:
        log.tx(m)
    assert log.held == 1499
    log.drain()
    assert log.held == 0
    for m in frames[1500:2500]:
        log.rx(m)
    log.release()  # drains; later frames go straight to the writer
    for m in frames[2500:2999]:
        log.tx(m)
    log.hold()
    log.tx(frames[2999])
    assert log.held == 1
    log.close()  # the last held frame is not lost
    back = read_log(path)
    assert log.frames_logged == len(back) == 3000
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in frames]
    assert [m.is_rx for m in back] == [False] * 1500 + [True] * 1000 + [False] * 500


def test_container_size_is_checked_before_any_file_is_made(tmp_path):
    with pytest.raises(LogFormatError, match="container_bytes"):
        FrameLog(tmp_path / "f.blf", container_bytes=10)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs,flag", [({"priority": 0}, "--rt-priority"), ({"priority": 100}, "--rt-priority"),
                                         ({"cpu": 4096}, "--cpu")])
def test_bad_scheduling_requests_name_the_flag(kwargs, flag):
    with pytest.raises(RtConfigError, match=flag):
        RealtimeSched(**kwargs)


def _kernel_grants_fifo() -> bool:
    """Asked of the kernel directly in a child process, not through hil.host.rtsched: whether
    this user may run at SCHED_FIFO (CAP_SYS_NICE or a non-zero RLIMIT_RTPRIO)."""
    probe = ("import os, sys\n"
             "try:\n    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))\nexcept OSError:\n    sys.exit(3)\n")
    return subprocess.run([sys.executable, "-c", probe], timeout=60).returncode == 0


GRANTED = _kernel_grants_fifo()

# In a child: drop every privilege to real-time scheduling (RLIMIT_RTPRIO 0 and, when root, to
# an unprivileged uid, which clears CAP_SYS_NICE), then ask through apply_realtime.
_REFUSED_CHILD = """
import json, os, resource, sys
from hil.host.rtsched import RealtimeSched, apply_realtime  # imported first: the files stay the owner's
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
if os.geteuid() == 0:
    os.setgid(65534)
    os.setuid(65534)
applied = apply_realtime(RealtimeSched(priority=10))
print(json.dumps({**applied.to_dict(), "now": os.sched_getscheduler(0) == os.SCHED_FIFO}))
"""


@pytest.mark.skipif(not GRANTED, reason="the kernel refuses SCHED_FIFO to this user (no CAP_SYS_NICE, "
                                        "RLIMIT_RTPRIO 0): the refusal is tested below")
def test_fifo_granted_by_the_kernel_is_applied_and_the_old_policy_comes_back():
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0))
    cpu = min(os.sched_getaffinity(0))
    applied = apply_realtime(RealtimeSched(priority=10, cpu=cpu))
    try:
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
        assert applied.policy == "SCHED_FIFO" and applied.priority == 10 and applied.refused == ""
        assert os.sched_getaffinity(0) == {cpu} and applied.cpu == cpu
    finally:
        restore(applied)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0)) == before
    assert set(applied.to_dict()) == {"policy", "priority", "cpu", "refused"}


def test_fifo_refused_by_the_kernel_is_said_and_the_run_stays_time_shared():
    status = open("/proc/self/status", encoding="ascii").read()
    cap_eff = int(next(line.split()[1] for line in status.splitlines() if line.startswith("CapEff:")), 16)
    if os.geteuid() != 0 and cap_eff & (1 << 23):  # CAP_SYS_NICE without root: setuid cannot drop it here
        pytest.skip("this non-root process holds CAP_SYS_NICE: no refusal can be forced")
    r = subprocess.run([sys.executable, "-c", _REFUSED_CHILD], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[3])
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert got["now"] is False and got["policy"] == "SCHED_OTHER" and got["priority"] == 0
    assert "sched_setscheduler(SCHED_FIFO, 10)" in got["refused"] and "not permitted" in got["refused"]


def test_rt_priority_is_refused_for_a_lockstep_plant_with_exit_2():
    r = subprocess.run([sys.executable, "-m", "hil.plant_server", "--transport", "slcan", "--port", "0",
                        "--rt-priority", "50"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--rt-priority" in r.stderr and "PORT" not in r.stdout


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2,
                    reason="each end needs a CPU of its own: two SCHED_FIFO loops pinned to one CPU starve each other")
def test_rig_at_fifo_against_a_fifo_plant_records_the_policy_and_logs_every_frame(tmp_path):
    cpus = sorted(os.sched_getaffinity(0))
    proc = PlantProcess(["--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "60",
                         "--rt-priority", "20", "--cpu", str(cpus[0]), "--log", str(tmp_path / "plant.blf")])
    try:
        r = subprocess.run([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel", proc.url,
                            "--duration", "0.3", "--rt-priority", "20", "--cpu", str(cpus[-1]),
                            "--out", str(tmp_path / "rig")], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert proc.stop(10.0) == 0
    finally:
        if proc.proc.returncode is None:
            proc.terminate(5.0)
    rec = json.loads((tmp_path / "rig" / "session.json").read_text())
    sched = rec["scheduling"]
    expected = "SCHED_FIFO" if GRANTED else "SCHED_OTHER"  # what the kernel told the probe
    assert sched["policy"] == expected and (sched["policy"] == "SCHED_FIFO") == (not sched["refused"])
    assert sched["cpu"] == cpus[-1] and (sched["priority"] == 20) == GRANTED
    assert "scheduling " + sched["policy"] in r.stdout
    assert proc.summary["scheduling"]["policy"] == expected and proc.summary["scheduling"]["cpu"] == cpus[0]
    # both logs were held and drained in the loops' slack: every frame is in the files
    assert len(read_log(tmp_path / "rig" / "frames.blf")) == rec["metrics"]["frames_logged"]
    plant_frames = read_log(tmp_path / "plant.blf")
    assert len(plant_frames) == proc.summary["frames_rx"] + proc.summary["frames_tx"]


def test_host_steal_share_from_two_readings():
    from hil.host.rtsched import host_cpu_ticks, steal_pct

    assert steal_pct((10, 1000), (30, 2000)) == pytest.approx(2.0)
    assert steal_pct((10, 1000), (10, 1000)) == -1.0 and steal_pct(None, (1, 2)) == -1.0
    now = host_cpu_ticks()
    if now is not None:  # Linux: /proc/stat's cpu line
        steal, total = now
        assert 0 <= steal <= total


def test_a_hold_without_slack_asks_to_be_drained_at_its_bound(tmp_path):
    from hil.wire.log import HOLD_MAX_FRAMES

    log = FrameLog(tmp_path / "f.blf")
    frames = _frames(HOLD_MAX_FRAMES)
    log.hold()
    for m in frames[:-1]:
        log.tx(m)
    assert not log.must_drain
    log.tx(frames[-1])
    assert log.must_drain
    log.drain()
    assert not log.must_drain and log.held == 0
    log.close()
    assert len(read_log(tmp_path / "f.blf")) == HOLD_MAX_FRAMES
