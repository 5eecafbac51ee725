"""How a control loop behaves on its host, for both ends: real-time scheduling, CPU pinning and
the host's steal (rtsched); bounded poll-then-block waits (pollwait)."""
