"""The `clips` reference agent: one CLIPS rule engine per robot (clipspy).

`robot.ClipsRobot` drives one robot with the rules in `rules/*.clp`;
`team.ClipsAgent` runs one per robot in process or a single one in a robot
pod; teammates coordinate over the refbox's team channel only.
"""
