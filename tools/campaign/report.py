"""`report.html` of a campaign: one self-contained file like the session reports
(tools.outputs.report: no script, no style sheet from elsewhere, plots as embedded PNGs), built from
the result rows.

Sections (stable ids): `summary` (the campaign, the counts, every invariant with its limit and
its pass / fail / n/a counts), `grid` (pass/fail over road class x speed and over fault x
mode/firmware), `worst` (per invariant the scenarios furthest from its limit, each with a
relative link to its logs), `distributions` (sigma_a, sigma_Fd and sigma_Preg by road class
and by speed).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

from tools.campaign.invariants import NAMES
from tools.campaign.results import failed_invariants
from tools.outputs.report import Report, esc, figure_img, fmt, table

WORST_N = 5
# how far a value is from its limit, bigger is worse, per invariant whose value is a number
_BADNESS = {
    "gates_exclusive": lambda v: v, "dead_time": lambda v: -v, "supercap_max": lambda v: v,
    "no_charge_at_cut": lambda v: v, "safe_within_limit": lambda v: v, "recovery": lambda v: v,
    "frames_lost": lambda v: v, "sigma_a_vs_passive": lambda v: v, "sigma_fd_vs_passive": lambda v: v,
    "unexplained_faults": lambda v: v,
}


def _grid(rows: list[dict], rkey, ckey, rlabel: str) -> str:
    cells: dict = defaultdict(lambda: [0, 0])
    rs, cs = [], []
    for r in rows:
        a, b = rkey(r), ckey(r)
        if a not in rs:
            rs.append(a)
        if b not in cs:
            cs.append(b)
        cells[(a, b)][0] += 0 if failed_invariants(r) else 1
        cells[(a, b)][1] += 1
    rs.sort(key=str)
    cs.sort(key=str)
    body = []
    classes = []
    for a in rs:
        row, cl = [a], [""]
        for b in cs:
            ok, n = cells.get((a, b), (0, 0))
            row.append(f"{ok}/{n}" if n else "-")
            cl.append("" if not n else ("pass" if ok == n else "fail"))
        body.append(row)
        classes.append(cl)
    return table([rlabel, *cs], body, classes)


def _value(v):
    return v if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _worst(rows: list[dict]) -> str:
    parts = []
    for name in NAMES:
        scored = []
        for r in rows:
            iv = r["invariants"][name]
            if iv["verdict"] == "n/a":
                continue
            v = _value(iv["value"])
            bad = 1 if iv["verdict"] == "fail" else 0
            score = _BADNESS[name](v) if name in _BADNESS and v is not None else 0
            scored.append(((bad, score), r, iv))
        if not scored:
            continue
        scored.sort(key=lambda t: t[0], reverse=True)
        items = []
        for _, r, iv in scored[:WORST_N]:
            link = (f'<a href="{esc(r["logs"])}">{esc(r["logs"])}</a>' if r.get("logs") else "no logs kept")
            cls = "fail" if iv["verdict"] == "fail" else "pass"
            items.append(f'<tr><td>{esc(r["id"])}</td><td>{esc(r["name"])}</td><td class="{cls}">'
                         f'{esc(iv["verdict"])}</td><td class="num">{esc(fmt(iv["value"]))}</td><td>{link}</td></tr>')
        limit = scored[0][2]["limit"]
        parts.append(f"<h3>{esc(name)} (limit {esc(limit)})</h3><table><tr><th>id</th><th>scenario</th>"
                     f"<th>verdict</th><th>value</th><th>logs</th></tr>{''.join(items)}</table>")
    return "".join(parts)


def _distributions(rows: list[dict]) -> str:
    from tools.outputs.plots import new_figure

    out = []
    for metric, label in (("sigma_a", "sigma_a (m/s^2)"), ("sigma_fd", "sigma_Fd (N)"),
                          ("sigma_preg", "sigma_Preg (W)")):
        for key, xlabel in (("road", "road class"), ("speed_m_s", "speed (m/s)")):
            groups: dict = defaultdict(list)
            for r in rows:
                v = r["metrics"].get(metric)
                if isinstance(v, (int, float)) and v == v:
                    groups[r["axes"][key]].append(v)
            if not groups:
                continue
            keys = sorted(groups)
            fig, ax = new_figure(height_in=2.6)
            a = ax[0][0]
            a.boxplot([groups[k] for k in keys], showfliers=True)
            a.set_xticks(range(1, len(keys) + 1), [f"{k:g}" if isinstance(k, float) else str(k) for k in keys])
            a.set_xlabel(xlabel)
            a.set_ylabel(label)
            a.set_title(f"{label} by {xlabel} ({sum(len(g) for g in groups.values())} scenarios)")
            a.grid(True, alpha=0.3)
            out.append(figure_img(fig, f"{metric} by {xlabel}"))
    return "".join(out) or "<p>no metrics</p>"


def _modes(entries: list[dict]) -> str:
    from tools.campaign.results import MODE_TABLE_METRICS

    if not entries:
        return "<p>no lqg scenario without a fault against a passive reference (set [bounds] to compare)</p>"

    def cell(v):
        return f"{v['mean']:+.1f} [{v['min']:+.1f}..{v['max']:+.1f}]" if v else "-"

    rows = [[e["road"], f"{e['speed_m_s']:g}", e["drive_mode"], e["scenarios"],
             *(cell(e[k]) for k, _ in MODE_TABLE_METRICS)] for e in entries]
    return ("<p>Each drive mode's change against the passive run of the same road (%, mean [min..max] over "
            "the cell's scenarios: policy lqg, no fault).</p>"
            + table(["road", "speed (m/s)", "mode", "scenarios", *(label for _, label in MODE_TABLE_METRICS)], rows))


def campaign_report(out: Path, campaign, rows: list[dict], summ: dict) -> Path:
    rep = Report(f"eha campaign {campaign.name}")
    inv_rows = [[n, v["limit"], v["pass"], v["fail"], v["n/a"]] for n, v in summ["invariants"].items()]
    inv_cls = [["", "", "", "fail" if v["fail"] else "pass", ""] for v in summ["invariants"].values()]
    head = table(["campaign", "sha256", "scenarios", "ran", "passed", "failed", "scenario wall time (s)"],
                 [[str(campaign.path), campaign.sha256[:16], summ["scenarios"], summ["ran"], summ["passed"],
                   len(summ["failed"]), summ["wall_s"]]])
    rep.add("summary", "Summary", f"<p>{esc(campaign.description)}</p>" + head
            + table(["invariant", "limit", "pass", "fail", "n/a"], inv_rows, inv_cls))
    rep.add("grid", "Pass / fail grid",
            "<p>Scenarios passing every invariant / scenarios, per cell.</p>"
            + _grid(rows, lambda r: r["axes"]["road"], lambda r: f"{r['axes']['speed_m_s']:g} m/s", "road")
            + _grid(rows, lambda r: r["axes"]["fault"], lambda r: f"{r['axes']['mode']}/{r['axes']['firmware']}",
                    "fault"))
    rep.add("modes", "Drive modes against passive", _modes(summ.get("modes_vs_passive") or []))
    rep.add("worst", "Worst scenarios per invariant", _worst(rows))
    rep.add("distributions", "Metric distributions", _distributions(rows))
    return rep.write(out / "report.html")
