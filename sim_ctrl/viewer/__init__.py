"""The game viewer: one self-contained HTML replay per report (`replay`), a live
page that follows a running refbox (`live`) and the tournament site of
print-results --html (`tournament`). Called by `sim_ctrl.cli.view` and
`sim_ctrl.cli.results`.
"""
