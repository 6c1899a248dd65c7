"""Playback on a robot: a small interface; the real one talks NAOqi through `qi`."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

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


@dataclass(frozen=True)
class NaoqiRobot:
    """A Pepper reached through NAOqi (`pip install 'gesturebot[robot]'`), e.g. tcp://host:9559."""

    url: str

    def play(self, timeline: Timeline) -> None:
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
        motion = session.service("ALMotion")
        motion.wakeUp()  # a resting robot has its motors off and would not move
        log.info("playing %d joints on %s", len(timeline.names), self.url)
        motion.angleInterpolation(list(timeline.names), [list(a) for a in timeline.angle_lists],
                                  [list(t) for t in timeline.time_lists], True)
