"""A viewer for the live-view benchmark (tools.perf.sessions): `python -m tools.perf.live_client
PORT` reads GET /stream of the live server on 127.0.0.1:PORT as a browser's EventSource would,
prints `CONNECTED` once the stream answered and `EVENTS N` (the samples it read) when the
stream ends. Its own process, so that reading the stream costs the measured loop nothing but
what a real viewer costs it."""

from __future__ import annotations

import http.client
import sys


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    port = int(args[0])
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
    conn.request("GET", "/stream")
    resp = conn.getresponse()
    if resp.status != 200:
        print(f"ERROR {resp.status}", flush=True)
        return 1
    print("CONNECTED", flush=True)
    events = 0
    for line in resp.fp:
        if line.startswith(b"data: "):
            events += 1
    print(f"EVENTS {events}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
