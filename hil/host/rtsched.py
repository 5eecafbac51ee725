"""Real-time scheduling of a HIL process: SCHED_FIFO priority and a CPU of its own.

A 1 kHz loop under the default time-sharing policy (SCHED_OTHER) is preempted by whatever
else the host runs; its period jitter is then the host's scheduling, not the harness. A bench
HIL host runs the controller and the plant as real-time tasks, each pinned to its own core,
which is what this module asks the kernel for:

    applied = apply_realtime(RealtimeSched(priority=50, cpu=1))   # before the loop
    ...
    restore(applied)                                              # after it (in-process callers)

`apply_realtime` never raises on a refusal: without CAP_SYS_NICE (or RLIMIT_RTPRIO) the
kernel answers EPERM, and the session then runs under SCHED_OTHER and says so. What was
applied goes into the session record (`RtApplied.to_dict()`: "policy", "priority", "cpu",
"refused"), so a jitter figure is always read with the policy it was measured under.

Linux keeps 5 % of each second for non-real-time tasks (kernel.sched_rt_runtime_us): a loop
that busy-waited its whole period at SCHED_FIFO would be throttled for 50 ms every second.
The HIL loops sleep in receive for most of each period and spin only its last part
(hil.controller.realtime), far below that budget.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from eha_common.errors import InputError

PRIORITY_MIN, PRIORITY_MAX = 1, 99


class RtConfigError(InputError):
    pass


@dataclass(frozen=True)
class RealtimeSched:
    """What to ask for: SCHED_FIFO at `priority` (None: leave the policy), pinned to `cpu`
    (None: leave the affinity)."""

    priority: int | None = None
    cpu: int | None = None

    def __post_init__(self) -> None:
        if self.priority is not None and not (isinstance(self.priority, int)
                                              and PRIORITY_MIN <= self.priority <= PRIORITY_MAX):
            raise RtConfigError(f"--rt-priority {self.priority!r}: expected an integer "
                                f"{PRIORITY_MIN}..{PRIORITY_MAX} (SCHED_FIFO)")
        if self.cpu is not None:
            allowed = sorted(os.sched_getaffinity(0))
            if not isinstance(self.cpu, int) or self.cpu not in allowed:
                raise RtConfigError(f"--cpu {self.cpu!r}: expected one of this process's CPUs {allowed}")

    @property
    def requested(self) -> bool:
        return self.priority is not None or self.cpu is not None


@dataclass(frozen=True)
class RtApplied:
    policy: str  # "SCHED_FIFO" or "SCHED_OTHER" (what the loop ran under)
    priority: int
    cpu: int | None  # the one CPU pinned to, None when not pinned
    refused: str  # why a request was refused ("" when granted or nothing asked)
    previous_policy: int
    previous_priority: int
    previous_affinity: frozenset[int]

    def to_dict(self) -> dict:
        return {"policy": self.policy, "priority": self.priority, "cpu": self.cpu, "refused": self.refused}


def _policy_name(policy: int) -> str:
    return {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR",
            getattr(os, "SCHED_BATCH", -1): "SCHED_BATCH", getattr(os, "SCHED_IDLE", -2): "SCHED_IDLE"}.get(
        policy, f"policy {policy}")


def apply_realtime(req: RealtimeSched) -> RtApplied:
    """Ask for `req` for this process; what the kernel granted comes back (never raises for a
    refusal: the reason is in `refused`)."""
    prev_policy = os.sched_getscheduler(0)
    prev_priority = os.sched_getparam(0).sched_priority
    prev_affinity = frozenset(os.sched_getaffinity(0))
    refused = []
    cpu = None
    if req.cpu is not None:
        try:
            os.sched_setaffinity(0, {req.cpu})
            cpu = req.cpu
        except OSError as exc:
            refused.append(f"sched_setaffinity(cpu {req.cpu}): {exc.strerror}")
    if req.priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(req.priority))
        except OSError as exc:
            refused.append(f"sched_setscheduler(SCHED_FIFO, {req.priority}): {exc.strerror}")
    policy = os.sched_getscheduler(0)
    return RtApplied(_policy_name(policy), os.sched_getparam(0).sched_priority, cpu, "; ".join(refused),
                     prev_policy, prev_priority, prev_affinity)


def restore(applied: RtApplied) -> None:
    """Back to the policy and affinity the process had before `apply_realtime`."""
    try:
        os.sched_setscheduler(0, applied.previous_policy, os.sched_param(applied.previous_priority))
    except OSError:
        pass  # dropping a real-time policy is always allowed; a refusal here changes nothing
    try:
        os.sched_setaffinity(0, applied.previous_affinity)
    except OSError:
        pass  # the previous set was granted before, so it is still a valid set


def host_cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) of this machine's CPU time in clock ticks since boot (/proc/stat; None
    where there is none). Steal is time a hypervisor ran something else while this guest's
    virtual CPU was ready to run: no scheduling policy inside the guest can win it back, so a
    real-time figure is read together with the steal share over the same interval."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    values = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return values[7], sum(values)


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float:
    """Steal as a percentage of all CPU time between two host_cpu_ticks() readings (-1.0 when
    either is missing or no time passed)."""
    if before is None or after is None or after[1] <= before[1]:
        return -1.0
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


def percentile(sorted_values, q: float) -> float:
    """Nearest-rank percentile of an ascending sequence (q in 0..100; 0.0 when empty)."""
    if not sorted_values:
        return 0.0
    rank = max(1, min(len(sorted_values), int(-(-q * len(sorted_values) // 100))))
    return float(sorted_values[rank - 1])
