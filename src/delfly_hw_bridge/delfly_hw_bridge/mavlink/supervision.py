"""Link supervision by heartbeat timeout, as a clock-driven state machine without threads."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class LinkState(enum.Enum):
    """WAITING: no heartbeat yet; CONNECTED: heartbeats arrive; LOST: they stopped."""

    WAITING = 'waiting'
    CONNECTED = 'connected'
    LOST = 'lost'


@dataclass(frozen=True)
class LinkEvent:
    """A state change, with the time since the last heartbeat when it was detected."""

    state: LinkState
    time: float
    since_heartbeat: float


class HeartbeatSupervisor:
    """Declares the link lost when no heartbeat arrived for `timeout` seconds."""

    def __init__(self, timeout: float) -> None:
        if not timeout > 0:
            raise ValueError(f'heartbeat timeout must be positive, got {timeout}')
        self.timeout = timeout
        self.state = LinkState.WAITING
        self.last_heartbeat: float | None = None
        self.losses = 0
        self.recoveries = 0

    def heartbeat(self, now: float) -> LinkEvent | None:
        """Record a heartbeat from the target; returns the CONNECTED event on (re)connection."""
        since = 0.0 if self.last_heartbeat is None else now - self.last_heartbeat
        self.last_heartbeat = now
        if self.state is LinkState.CONNECTED:
            return None
        if self.state is LinkState.LOST:
            self.recoveries += 1
        self.state = LinkState.CONNECTED
        return LinkEvent(LinkState.CONNECTED, now, since)

    def poll(self, now: float) -> LinkEvent | None:
        """Check the timeout; returns the LOST event once per loss."""
        if self.state is not LinkState.CONNECTED or self.last_heartbeat is None:
            return None
        since = now - self.last_heartbeat
        if since < self.timeout:
            return None
        self.state = LinkState.LOST
        self.losses += 1
        return LinkEvent(LinkState.LOST, now, since)

    @property
    def connected(self) -> bool:
        """Whether commanding is allowed."""
        return self.state is LinkState.CONNECTED
