"""The bundled simulator of the RCLL production phase.

`Game` (in `game`) owns one virtual clock, one event queue and one seeded
random generator; machines, robots, orders and the referee are processes on
that clock. Nothing here reads the wall clock or knows about tournaments.
"""
