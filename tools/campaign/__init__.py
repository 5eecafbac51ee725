"""Scenario campaigns (`eha campaign FILE.toml --out DIR`): a matrix of closed-loop scenarios
over road class, speed, duration, seeds, initial supercap voltage, parameter set, policy,
firmware build and faults, each run in process or over the wire, each checked against the
same named invariants, resumable scenario by scenario.

* `spec`: the campaign file, checked and expanded into `Scenario`s;
* `firmware`: the gain table designed for each parameter set (and its C library);
* `scenario`: one scenario in whichever process runs it (`run_job`);
* `invariants`: the checks and their limits;
* `results`: the output directory (identity, results.jsonl, results.csv, junit.xml, summary);
* `report`: report.html;
* `run`: the whole campaign on an executor (tools.executor), with stop and resume.

docs/workflows.md#scenario-campaigns describes the file, the checks and the outputs.
"""
