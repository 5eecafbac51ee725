"""The live view of a running session (docs/live.md): the loop publishes decimated display
samples into a bounded shared-memory ring (`ring`), a server in its own process serves them as
server-sent events and a page (`server`, `static/`); `address` parses and checks `--live`."""
