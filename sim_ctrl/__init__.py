"""sim_ctrl: a tournament platform for the RoboCup Logistics League (RCLL).

The package bundles a simulator of the RCLL production phase (`sim_ctrl.sim`),
the wire vocabulary agents and referee share (`sim_ctrl.protocol`), reference
agents (`sim_ctrl.agents`) and the command line (`sim_ctrl.cli`).
"""

__version__ = "0.1.0"
