"""The PDDL planning agent: domain, problem generation, planning and dispatch."""
