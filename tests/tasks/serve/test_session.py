"""A live session: timed word/keypoint events in, 10-frame motion steps out (no network)."""

from __future__ import annotations

import numpy as np
import pytest

from storage_schemas.core.skeleton import N_KEYPOINTS
from tasks.pepper import JOINT_NAMES, PEPPER_LIMITS, TimelineConfig
from tasks.serve.session import (
    LISTENING,
    SPEAKING,
    ProtocolError,
    Session,
    SessionConfig,
)
from tests.tasks.learning.test_served_model import _generator, _person


def session(config: SessionConfig | None = None) -> Session:
    return Session(_generator("speaking", seed=1), _generator("listening", seed=2), config)


def word(who: str, text: str, start: float, end: float | None = None) -> dict:
    event = {"type": "word", "who": who, "word": text, "start_s": start}
    return event | ({"end_s": end} if end is not None else {})


def test_steps_follow_the_clock_one_step_ahead_and_listen_when_nobody_speaks():
    s = session()
    steps = s.due(0.0)
    assert [st.index for st in steps] == [0, 1]  # step 0 now, step 1 ahead of playback
    assert all(st.mode == LISTENING for st in steps)
    assert s.due(0.1) == []
    assert [st.index for st in s.due(0.45)] == [2]
    step = steps[0]
    assert step.keypoints.shape == (10, N_KEYPOINTS, 3)
    assert step.key_times_s.tolist() == pytest.approx([0.4])
    assert step.key_angles.shape == (1, len(JOINT_NAMES))


def test_a_robot_turn_speaks_one_word_per_step_and_starts_at_once():
    s = session()
    s.due(0.0)  # steps 0 and 1 are listening
    s.accept(word("robot", "Hello,", 0.5), now_s=0.5)
    first = s.due(0.5)  # the first word of the turn: motion now, not at the next tick
    assert [(st.index, st.mode, st.words) for st in first] == [(2, SPEAKING, ("hello",))]
    for i, w in enumerate(["you", "know", "this"]):
        s.accept(word("robot", w, 0.9 + 0.4 * i), now_s=0.5)
    later = s.due(1.7)
    assert [(st.mode, st.words[-1]) for st in later] == [(SPEAKING, "you"), (SPEAKING, "know"),
                                                         (SPEAKING, "this")]
    assert later[-1].words == ("hello", "you", "know", "this")  # one window, growing
    assert s.due(2.1)[0].mode == LISTENING  # the robot has nothing more to say


def test_eight_robot_words_fill_a_window_and_start_the_next():
    s = session()
    for i in range(8):
        s.accept(word("robot", f"w{i}", 0.4 * i), now_s=0.0)
    steps = s.due(3.2)
    assert [len(st.words) for st in steps[:8]] == [1, 2, 3, 4, 5, 6, 7, 1]


def test_listening_uses_the_humans_words_of_the_window():
    s = session()
    s.accept(word("human", "what", 0.0, 0.3), now_s=0.0)
    s.accept(word("human", "big", 0.45, 0.7), now_s=0.5)
    steps = s.due(0.5)
    assert steps[0].words == ("what",)  # produced at 0.0 s: 'big' was not said yet
    assert steps[-1].words == ("what", "big")


def test_keypoints_of_the_human_change_the_listening_motion():
    still, moving = session(), session()
    person = _person(40, seed=5)
    for f in range(40):
        moving.accept({"type": "keypoints", "t_s": f / 25, "keypoints": person[f].tolist()},
                      now_s=f / 25)
    a = [st.keypoints for st in still.due(1.6)]
    b = [st.keypoints for st in moving.due(1.6)]
    assert not np.allclose(a[-1], b[-1])


def test_turn_changes_stay_within_peppers_limits_and_velocities():
    s = session()
    times, angles = [0.0], [np.array([s._pose[n] for n in JOINT_NAMES])]
    t = 0.0
    for turn in range(6):
        who = "robot" if turn % 2 else "human"
        for i in range(5):
            s.accept(word(who, f"w{turn}{i}", t + 0.4 * i), now_s=t)
        for step in s.due(t + 2.0):
            times.extend(step.key_times_s.tolist())
            angles.extend(step.key_angles)
        t += 2.0
    times, angles = np.array(times), np.stack(angles)
    fraction = TimelineConfig().speed_fraction
    for j, name in enumerate(JOINT_NAMES):
        limit = PEPPER_LIMITS[name]
        assert (angles[:, j] >= limit.lower - 1e-9).all() and (angles[:, j] <= limit.upper
                                                                + 1e-9).all()
        speed = np.abs(np.diff(angles[:, j])) / np.diff(times)
        assert speed.max() <= limit.velocity * fraction + 1e-6, name
    assert np.all(np.diff(times) > 0)


@pytest.mark.parametrize("event, message", [
    ({"type": "wave"}, "unknown event type"),
    ("hello", "JSON object"),
    ({"type": "word", "who": "dog", "word": "hi", "start_s": 0}, "'who' must be one of"),
    ({"type": "word", "who": "robot", "word": "", "start_s": 0}, "non-empty string"),
    ({"type": "word", "who": "robot", "word": "two words", "start_s": 0}, "one word"),
    ({"type": "word", "who": "robot", "word": "hi", "start_s": "soon"}, "finite number"),
    ({"type": "word", "who": "robot", "word": "hi", "start_s": float("nan")}, "finite number"),
    ({"type": "word", "who": "robot", "word": "hi", "start_s": -1}, "before the session"),
    ({"type": "word", "who": "robot", "word": "hi", "start_s": 1e6}, "ahead of the session"),
    ({"type": "word", "who": "robot", "word": "hi", "start_s": 1, "end_s": 0.5}, "before"),
    ({"type": "keypoints", "t_s": 0.1, "keypoints": [[0, 0]] * 12}, "12 finite"),
    ({"type": "keypoints", "t_s": 0.1, "keypoints": "x"}, "12"),
])
def test_malformed_events_are_refused_with_a_clear_message(event, message):
    s = session()
    with pytest.raises(ProtocolError, match=message):
        s.accept(event, now_s=0.0)
    s.due(0.5)  # the session goes on


def test_out_of_order_events_are_refused_and_the_session_goes_on():
    s = session()
    s.accept(word("robot", "one", 1.0), now_s=0.0)
    with pytest.raises(ProtocolError, match="out of order"):
        s.accept(word("robot", "zero", 0.5), now_s=0.0)
    s.accept({"type": "keypoints", "t_s": 0.2, "keypoints": _person(1)[0].tolist()}, 0.2)
    with pytest.raises(ProtocolError, match="out of order"):
        s.accept({"type": "keypoints", "t_s": 0.2, "keypoints": _person(1)[0].tolist()}, 0.2)
    s.accept(word("human", "zero", 0.5), now_s=0.0)  # each speaker has its own order
    assert [st.mode for st in s.due(1.0)] == [LISTENING, LISTENING, SPEAKING, LISTENING]


def test_too_many_words_ahead_are_refused():
    s = session(SessionConfig(max_pending_words=3))
    for i in range(3):
        s.accept(word("robot", "w", 10 + i), now_s=0.0)
    with pytest.raises(ProtocolError, match="too many robot words"):
        s.accept(word("robot", "w", 20), now_s=0.0)


def test_sessions_are_isolated_and_deterministic():
    events = [word("human", "hi", 0.1), word("robot", "hello", 0.9), word("robot", "you", 1.3)]
    a, b, c = session(), session(), session()
    for e in events:
        a.accept(e, 0.0)
        c.accept(e, 0.0)
    b.accept(word("robot", "big", 0.0), 0.0)  # another conversation meanwhile
    first = [st.keypoints for st in a.due(2.0)]
    b.due(2.0)
    again = [st.keypoints for st in c.due(2.0)]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x, y)

