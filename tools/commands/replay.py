"""`eha replay LOG --firmware py|c`: a logged session's sensor frames through a firmware build
offline, its commands compared with the logged ones (hil.controller.replay); exit 0 when every
command matches, 1 at a difference (the first one is named), 2 on a bad log."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from eha_common.errors import InputError
from eha_common.fileio import write_json_atomic
from firmware_py.controller import POLICY_LQG
from hil.controller.replay import replay
from hil.controller.session import FIRMWARE_BUILDS, FIRMWARE_POLICIES
from hil.wire.log import read_log


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="the session's frame log (BLF or ASC), as a demo, rig or fault-matrix run wrote it")
    parser.add_argument("--firmware", choices=FIRMWARE_BUILDS, default="py", help="the build to replay through")
    parser.add_argument("--policy", choices=sorted(FIRMWARE_POLICIES), default=None,
                        help="the firmware's policy (default: the session.json beside LOG says, else lqg)")
    parser.add_argument("--json", metavar="OUT", default=None, help="also write the result here")


def _policy_of(log: Path, given: str | None) -> int:
    if given is not None:
        return FIRMWARE_POLICIES[given]
    rec = log.parent / "session.json"
    if rec.is_file():
        try:
            return int(json.loads(rec.read_text(encoding="utf-8"))["configuration"]["policy"])
        except (ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{rec}: configuration.policy: expected the session record's integer policy "
                             f"({type(exc).__name__})") from exc
    return POLICY_LQG


def run(args: argparse.Namespace) -> int:
    log = Path(args.log)
    if not log.is_file():
        raise InputError(f"{log}: no such log file")
    try:
        frames = read_log(log)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise several kinds on a bad file
        raise InputError(f"{log}: not a readable log ({type(exc).__name__}: {exc}); eha log-recover reads a "
                         f"cut-off one") from exc
    res = replay(frames, firmware=args.firmware, policy=_policy_of(log, args.policy))
    if args.json:
        write_json_atomic(args.json, res.to_dict())
    d = res.first_difference
    print(f"replayed {res.commands} commands of {log} ({res.mode}) through firmware {args.firmware}: "
          f"{res.differences} differences" + (f"; first at tick {d['tick']}: logged {d['logged']}, "
                                              f"replayed {d['replayed']}" if d else ""))
    return 1 if res.differences else 0
