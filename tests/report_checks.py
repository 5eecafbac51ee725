"""Checks of the self-contained report.html the session commands write (tools.outputs.report)."""

from __future__ import annotations

import base64
import re


def check_self_contained_report(path, sections, min_images):
    """report.html: there, no reference to anything outside the file, the sections named, and
    at least `min_images` embedded PNGs that decode as PNG."""
    text = path.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>") and text.rstrip().endswith("</html>")
    for ref in ("http://", "https://", "//cdn"):
        assert ref not in text, ref
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:|#)""", text), "a reference to another file"
    for sid in sections:
        assert f'<section id="{sid}">' in text, sid
    images = re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) >= min_images, [a for a, _ in images]
    for _, b64 in images:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    return text, [a for a, _ in images]
