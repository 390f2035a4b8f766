"""Names shared by the referee and the agents: teams, colours, machine states.

Every value is the upper-case string that travels in messages, spelled as in
the referee box's protobuf enums (rules §9.2), so a report or a message reads
the same as the original's. `StrEnum` members compare equal to those strings.
"""

from __future__ import annotations

from enum import StrEnum


class Team(StrEnum):
    CYAN = "CYAN"
    MAGENTA = "MAGENTA"

    @property
    def prefix(self) -> str:
        """The machine and robot name prefix: "C" or "M"."""
        return self.value[0]

    @property
    def other(self) -> Team:
        return Team.MAGENTA if self is Team.CYAN else Team.CYAN

    @property
    def slot(self) -> int:
        """Position in [cyan, magenta] pairs such as total-points."""
        return 0 if self is Team.CYAN else 1


class BaseColor(StrEnum):
    RED = "BASE_RED"
    BLACK = "BASE_BLACK"
    SILVER = "BASE_SILVER"
    # Cap carriers on the cap-station shelves are transparent bases (rulebook
    # 2016 §5.2.3); no order asks for this colour.
    CLEAR = "BASE_CLEAR"


class RingColor(StrEnum):
    BLUE = "RING_BLUE"
    GREEN = "RING_GREEN"
    ORANGE = "RING_ORANGE"
    YELLOW = "RING_YELLOW"


class CapColor(StrEnum):
    BLACK = "CAP_BLACK"
    GREY = "CAP_GREY"


class MachineType(StrEnum):
    BS = "BS"
    DS = "DS"
    RS = "RS"
    CS = "CS"


class MachineState(StrEnum):
    IDLE = "IDLE"
    BROKEN = "BROKEN"
    PREPARED = "PREPARED"
    PROCESSING = "PROCESSING"
    PROCESSED = "PROCESSED"
    READY_AT_OUTPUT = "READY-AT-OUTPUT"
    WAIT_IDLE = "WAIT-IDLE"
    DOWN = "DOWN"


class MachineSide(StrEnum):
    INPUT = "INPUT"
    OUTPUT = "OUTPUT"


class CsOperation(StrEnum):
    RETRIEVE_CAP = "RETRIEVE_CAP"
    MOUNT_CAP = "MOUNT_CAP"


class ShelfSpot(StrEnum):
    LEFT = "LEFT"
    MIDDLE = "MIDDLE"
    RIGHT = "RIGHT"


class Complexity(StrEnum):
    C0 = "C0"
    C1 = "C1"
    C2 = "C2"
    C3 = "C3"

    @property
    def rings(self) -> int:
        return int(self.value[1])


class GamePhase(StrEnum):
    PRE_GAME = "PRE_GAME"
    PRODUCTION = "PRODUCTION"
    POST_GAME = "POST_GAME"


class GameState(StrEnum):
    WAIT_START = "WAIT_START"
    RUNNING = "RUNNING"
    PAUSED = "PAUSED"


class SkillStatus(StrEnum):
    RUNNING = "RUNNING"
    FINAL = "FINAL"
    FAILED = "FAILED"


class AgentStatus(StrEnum):
    """How a team's agent behaved during a game (STYLE: agent faults are data)."""

    OK = "OK"
    NONE = "NONE"  # no agent: single-team game or a team with no robots
    CRASHED = "CRASHED"
    TIMEOUT = "TIMEOUT"
    DISCONNECTED = "DISCONNECTED"
    MISSING = "MISSING"


# Machine names per team (rules §2.4), in the order the referee lists them.
MACHINE_SUFFIXES: tuple[str, ...] = ("BS", "DS", "RS1", "RS2", "CS1", "CS2")


def machine_names(team: Team) -> list[str]:
    return [f"{team.prefix}-{suffix}" for suffix in MACHINE_SUFFIXES]


def robot_name(team: Team, number: int) -> str:
    """Robots are named as in rc11-sim-ctrl's templates: C-R1 … C-R3, M-R1 … M-R3."""
    return f"{team.prefix}-R{number}"
