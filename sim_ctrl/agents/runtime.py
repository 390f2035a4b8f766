"""Deprecated location of the task runtime: use `sim_ctrl.protocol.tasks`."""

from sim_ctrl.protocol.tasks import (
    Acquire,
    Action,
    ActionFailed,
    Prepare,
    Skill,
    Task,
    TaskAgent,
    WaitUntil,
)
from sim_ctrl.protocol.world import World

__all__ = [
    "Acquire",
    "Action",
    "ActionFailed",
    "Prepare",
    "Skill",
    "Task",
    "TaskAgent",
    "WaitUntil",
    "World",
]
