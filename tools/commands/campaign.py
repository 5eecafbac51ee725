"""`eha campaign FILE.toml --out DIR`: a scenario campaign (tools.campaign).

Prints the size of the expanded matrix before anything runs (`--dry-run` lists it and stops);
runs in this process, on a Dask LocalCluster (`--workers N`) or on an existing scheduler
(`--scheduler tcp://HOST:PORT`). Exit 0 when every invariant of every scenario held, 1 when
one did not (a crashed or timed-out scenario included), 2 on bad input (the file and key
named, or an --out of another campaign file), 128 + N when signal N stopped it (what finished
is kept; the same command again runs only what is missing)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.host.stopping import stop_on_signals
from tools.cliargs import add_executor_arguments, check_executor_args, executor_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE.toml", help="the campaign file (schema eha-campaign)")
    parser.add_argument("--out", default=None, help="output directory (default out/campaign/<the file's name>); "
                                                    "an existing one of the same file is resumed")
    parser.add_argument("--dry-run", action="store_true", help="list the expanded matrix and stop")
    add_executor_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from tools.campaign.run import describe, print_summary, run_campaign
    from tools.campaign.spec import load_campaign

    check_executor_args(args)
    campaign = load_campaign(args.file)
    print(describe(campaign), flush=True)
    if args.dry_run:
        for sc in campaign.scenarios:
            print(f"{sc.id} {sc.name}")
        return 0
    out = Path(args.out) if args.out else Path("out") / "campaign" / campaign.name
    with stop_on_signals() as stop:
        code, summ = run_campaign(campaign, out, lambda: executor_from_args(args), stop,
                                  progress=lambda m: print(m, flush=True))
    if summ is None:
        print(f"eha campaign: stopped by {stop.reason.upper()}; the finished scenarios are in {out}/results.jsonl "
              f"(run the same command again to finish)", file=sys.stderr)
        return code
    print_summary(summ, out)
    if code:
        print(f"eha campaign: {len(summ['failed'])} scenario(s) failed an invariant: "
              f"{', '.join(summ['failed'][:10])}{' ...' if len(summ['failed']) > 10 else ''}", file=sys.stderr)
    return code
