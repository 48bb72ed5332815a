"""Terminal event codes of the toy environment, as the env writes them under ``event``.

Examples:
    >>> Event.COLLISION, int(Event.OFF_ROUTE), EVENT_NAMES[Event.OFF_ROAD]
    (<Event.COLLISION: 1>, 3, 'off_road')
    >>> EVENT_CODES["collision"]
    1
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["EVENT_CODES", "EVENT_NAMES", "Event"]


class Event(IntEnum):
    """Why an episode terminated; ``NONE`` while it runs or when it ends by time-out (truncation)."""

    NONE = 0
    COLLISION = 1
    OFF_ROAD = 2
    OFF_ROUTE = 3


#: names by code: ``EVENT_NAMES[code]``
EVENT_NAMES: tuple[str, ...] = tuple(event.name.lower() for event in Event)
#: codes by name
EVENT_CODES: dict[str, int] = {name: code for code, name in enumerate(EVENT_NAMES)}
