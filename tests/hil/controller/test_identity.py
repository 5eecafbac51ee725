"""Identity on the wire: at start the controller and the plant exchange their DBC hashes
(HIL_HELLO / HIL_HELLO_ACK); a mismatch is refused, exit 2, both hashes named; a rig that never
answers is recorded unchecked and the session goes on. `eha --version` says which package, DBC
and firmware build this is."""

from __future__ import annotations

import json
import subprocess
import sys

from slcan_relay import SlcanRelay

from firmware_py.controller import Controller
from hil.controller.session import LockstepSession, firmware_build_id
from hil.transport import CanTransport
from hil.wire.codec import DBC_PATH, FrameCodec


def test_matching_dbcs_are_recorded_on_both_ends(plants):
    proc = plants("--transport", "slcan", "--port", "0", "--duration", "5")
    link = CanTransport("slcan", proc.url, 1_000_000)
    session = LockstepSession(link, Controller())
    try:
        session.start(seed=1)
        session.run(5)
        session.stop()
    finally:
        link.close()
    assert proc.stop(10.0) == 0
    own = FrameCodec().dbc_hash
    assert session.record()["peer_identity"] == {"checked": True, "dbc_hash": own, "controller_dbc_hash": own}
    assert proc.summary["dbc_hash"] == own
    assert proc.summary["controller"] == {"dbc_hash": own, "firmware_build": firmware_build_id()[:4], "dbc_match": True}


def test_a_plant_with_another_dbc_is_refused_naming_both_hashes(plants, tmp_path):
    other = tmp_path / "rig_rev_b.dbc"
    text = DBC_PATH.read_text(encoding="utf-8")
    other.write_text(text.replace('VERSION "eha-hil 1"', 'VERSION "eha-hil 1b"', 1), encoding="utf-8")
    theirs = FrameCodec(other).dbc_hash
    own = FrameCodec().dbc_hash
    assert theirs != own
    proc = plants("--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "30", "--dbc", str(other))
    r = subprocess.run([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel", proc.url,
                        "--duration", "1", "--out", str(tmp_path / "rig")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stdout + r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "DBC mismatch" in line and own in line and theirs in line
    rec = json.loads((tmp_path / "rig" / "session.json").read_text())
    assert rec["status"] == "failed" and rec["peer_identity"]["dbc_hash"] == theirs
    proc.terminate(10.0)
    assert proc.summary["controller"]["dbc_match"] is False and proc.summary["steps"] == 0


def test_eha_version_names_package_dbc_and_firmware_build():
    r = subprocess.run([sys.executable, "-m", "tools.cli", "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    from importlib.metadata import version
    assert version("eha-hil") in r.stdout and FrameCodec().dbc_hash in r.stdout and firmware_build_id() in r.stdout


def test_a_rig_that_never_answers_hello_is_recorded_unchecked_and_the_session_goes_on(plants, tmp_path):
    """docs/wire.md#identity-at-start: no HIL_HELLO_ACK within 1 s -> `checked: false`, the run
    completes. The peer is the real-time plant behind a relay that never lets HIL_HELLO through
    (a rig whose software predates it)."""
    hello_id = FrameCodec().spec("HIL_HELLO").frame_id
    proc = plants("--transport", "slcan", "--port", "0", "--mode", "realtime", "--duration", "30")
    relay = SlcanRelay(proc.port, drop=lambda msg: msg.arbitration_id == hello_id)
    try:
        r = subprocess.run([sys.executable, "-m", "tools.cli", "rig", "--interface", "slcan", "--channel", relay.url,
                            "--duration", "0.5", "--out", str(tmp_path / "rig")], capture_output=True, text=True,
                           timeout=60)
    finally:
        relay.close()
    assert r.returncode == 0, r.stdout + r.stderr
    assert [m.arbitration_id for m in relay.dropped] == [hello_id]     # sent once, never seen by the plant
    own = FrameCodec().dbc_hash
    rec = json.loads((tmp_path / "rig" / "session.json").read_text())
    assert rec["status"] == "complete" and rec["metrics"]["ticks"] == 500
    assert rec["peer_identity"] == {"checked": False, "dbc_hash": None, "controller_dbc_hash": own}
    assert proc.stop(10.0) == 0 and proc.summary["reason"] == "stop_frame"
    assert proc.summary["controller"] is None     # the plant never heard from the controller's identity
