"""JUnit XML, the report format CI servers show as tests: one `testsuites` root holding one
`testsuite` with its `properties` and one `testcase` per case, each passed, failed (one
`failure` with a message, a type and a text) or skipped. Used by `eha faults --junit` (one
case per fault) and `eha campaign` (one case per scenario)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Iterable, Sequence


@dataclass(frozen=True)
class JunitCase:
    classname: str
    name: str
    time_s: float = 0.0
    failure: tuple[str, str, str] | None = None   # message, type, text
    skipped: str | None = None                     # the reason it did not run
    system_out: str | None = None


def junit_document(root_name: str, suite_name: str, properties: Iterable[tuple[str, object]],
                   cases: Sequence[JunitCase]) -> str:
    """The XML text (declaration included) of one suite of `cases`; the suite's time is the
    sum of its cases' times."""
    root = ET.Element("testsuites", name=root_name)
    suite = ET.SubElement(root, "testsuite", name=suite_name)
    props = ET.SubElement(suite, "properties")
    for key, value in properties:
        ET.SubElement(props, "property", name=key, value=str(value))
    failures = skipped = 0
    wall = 0.0
    for c in cases:
        tc = ET.SubElement(suite, "testcase", classname=c.classname, name=c.name, time=f"{c.time_s:.3f}")
        if c.skipped is not None:
            skipped += 1
            ET.SubElement(tc, "skipped", message=c.skipped)
            continue
        wall += c.time_s
        if c.failure is not None:
            failures += 1
            message, kind, text = c.failure
            f = ET.SubElement(tc, "failure", message=message, type=kind)
            f.text = text
        if c.system_out is not None:
            out = ET.SubElement(tc, "system-out")
            out.text = c.system_out
    for el in (root, suite):
        el.set("tests", str(len(cases)))
        el.set("failures", str(failures))
        el.set("errors", "0")
        el.set("skipped", str(skipped))
        el.set("time", f"{wall:.3f}")
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
