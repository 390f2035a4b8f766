"""The referee box as a process: one simulated game served over TCP.

`settings` gathers the configuration (flags, `RCLL_REFBOX_*` environment,
an optional YAML file); `server` runs the game and speaks the JSON-RPC line
protocol of `docs/protocol.md` with agents in other processes.
"""
