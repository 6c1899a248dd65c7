"""Playback on a robot: a small interface; the real one talks NAOqi through `qi`."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from storage_schemas.core.errors import GesturebotError
from tasks.pepper.timeline import Timeline

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# Playback on a robot (docs/architecture.md, rule 9: a small interface; the real one talks NAOqi
# via `qi`)


class RobotError(GesturebotError):
    """The robot cannot be used: `qi` missing, robot unreachable, or ALMotion refused."""


class Robot(Protocol):
    def play(self, timeline: Timeline) -> None: ...


@dataclass
class NaoqiRobot:
    """A Pepper reached through NAOqi (`pip install 'gesturebot[robot]'`), e.g. tcp://host:9559."""

    url: str
    _motion: Any = field(default=None, repr=False)

    def motion(self) -> Any:
        """The robot's ALMotion service, connected (and woken up) on first use."""
        if self._motion is not None:
            return self._motion
        try:
            import qi  # optional extra `robot`
        except ImportError:
            raise RobotError(
                "playing on a robot needs the `qi` package: pip install 'gesturebot[robot]' "
                "(or leave out --robot to only write the timeline)"
            ) from None
        session = qi.Session()
        try:
            session.connect(self.url)
        except RuntimeError as exc:
            raise RobotError(
                f"cannot reach the robot at {self.url}: {exc}; check that it is on, on this "
                "network, and that the address looks like tcp://<robot-ip>:9559"
            ) from None
        self._motion = session.service("ALMotion")
        self._motion.wakeUp()  # a resting robot has its motors off and would not move
        return self._motion

    def play(self, timeline: Timeline) -> None:
        """Play a whole timeline (blocks until it ends)."""
        log.info("playing %d joints on %s", len(timeline.names), self.url)
        self.motion().angleInterpolation(list(timeline.names),
                                         [list(a) for a in timeline.angle_lists],
                                         [list(t) for t in timeline.time_lists], True)

    def post(self, names: Sequence[str], angle_lists: Sequence[Sequence[float]],
             time_lists: Sequence[Sequence[float]]) -> None:
        """Start key frames (times from now) without waiting: a live session's next step."""
        self.motion().post.angleInterpolation(list(names), [list(a) for a in angle_lists],
                                              [list(t) for t in time_lists], True)
