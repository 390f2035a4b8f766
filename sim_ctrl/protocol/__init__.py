"""The vocabulary and messages that agents and the referee exchange.

Nothing here imports the simulator or the orchestration: agents depend only
on this package.
"""
