"""A whole campaign: expand, prepare the firmware, run what is missing on the executor, keep
every row as it comes, write the tables and the report, and say whether every invariant held.

Exit status (returned, the command passes it on): 0 every invariant of every scenario held;
1 one failed (a crashed or timed-out scenario included); 128 + N stopped by signal N, with
the finished scenarios kept in results.jsonl for the resume. Bad input raises InputError (2).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from pathlib import Path
from typing import Callable

from hil.host.stopping import StopRequest
from tools.campaign import invariants, scenario
from tools.campaign.firmware import prepare, ref_for
from tools.campaign.results import ResultStore, failed_invariants, write_tables
from tools.campaign.spec import Campaign, Scenario
from tools.executor import Executor


def describe(campaign: Campaign) -> str:
    by = Counter((sc.mode, sc.firmware) for sc in campaign.scenarios)
    parts = ", ".join(f"{n} {mode}/{fw}" for (mode, fw), n in sorted(by.items()))
    return f"campaign {campaign.name}: {len(campaign.scenarios)} scenarios ({parts})"


def crashed_row(sc: Scenario, label: str, error: Exception) -> dict:
    """The row of a scenario whose call never came back (its worker died, or it raised outside
    the scenario's own guard)."""
    text = f"{type(error).__name__}: {error}"
    return {"id": sc.id, "index": sc.index, "name": sc.name, "axes": sc.axes(), "firmware_label": label,
            "metrics": {}, "invariants": invariants.crashed(text), "error": text, "logs": "",
            "timing": {"wall_s": None, "worker": None}}


def run_campaign(campaign: Campaign, out: Path, make_executor: Callable[[], Executor], stop: StopRequest,
                 progress: Callable[[str], None] = print) -> tuple[int, dict | None]:
    """(exit status, summary); the summary is None when a stop request ended the run."""
    store = ResultStore(out, campaign)
    todo = [sc for sc in campaign.scenarios if sc.id not in store.rows]
    progress(f"[campaign] {len(store.rows)} scenario(s) already in {store.path}, {len(todo)} to run")
    if todo and not stop.requested:
        refs = prepare(campaign, out, progress)
        jobs = [{"scenario": sc, "firmware": ref_for(refs, sc), "run": campaign.run, "bounds": campaign.bounds_for(sc),
                 "out": str(out.resolve())} for sc in todo]
        t0 = time.perf_counter()
        if not stop.requested:
            with make_executor() as ex:
                progress(f"[campaign] running on {ex.describe()}")
                # the scenarios under way see the stop where they run (here, or on the workers)
                # and end at their next tick, their plant processes stopped and logs closed
                calls = ex.imap_calls(scenario.run_job, jobs, stop=stop, set_stop=scenario.set_stop)
                done = 0
                try:
                    for i, row, error in calls:
                        if stop.requested:
                            break   # what finished after the request is not kept: the resume runs it
                        if error is not None:
                            row = crashed_row(todo[i], jobs[i]["firmware"].label, error)
                        store.append(row)
                        done += 1
                        bad = failed_invariants(row)
                        progress(f"[campaign] {done}/{len(todo)} {row['id']} {row['name']}: "
                                 f"{'FAIL ' + ','.join(bad) if bad else 'ok'} "
                                 f"({row['timing']['wall_s']} s; {time.perf_counter() - t0:.1f} s elapsed)")
                finally:
                    calls.close()
    if stop.requested:
        return stop.exit_code(), None
    rows = store.ordered()
    summ = write_tables(out, campaign, rows)
    from tools.campaign.report import campaign_report

    campaign_report(out, campaign, rows, summ)
    return (1 if summ["failed"] else 0), summ


def print_summary(summ: dict, out: Path, file=sys.stdout) -> None:
    w = max([48, *(len(v["limit"]) for v in summ["invariants"].values())])
    print(f"{'invariant':<22} {'limit':<{w}} {'pass':>6} {'fail':>6} {'n/a':>6}", file=file)
    for name, v in summ["invariants"].items():
        print(f"{name:<22} {v['limit']:<{w}} {v['pass']:>6} {v['fail']:>6} {v['n/a']:>6}", file=file)
    from tools.campaign.results import modes_table_text

    modes = modes_table_text(summ.get("modes_vs_passive") or [])
    if modes:
        print(modes, file=file)
    print(f"{summ['passed']}/{summ['ran']} scenarios held every invariant; results in {out}/ (results.csv, "
          f"results.jsonl, junit.xml, report.html, summary.json)", file=file)
