"""The agent interface, re-exported for agent authors: see `sim_ctrl.protocol.agent`."""

from sim_ctrl.protocol.agent import Agent, Message

__all__ = ["Agent", "Message"]
