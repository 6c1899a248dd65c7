"""The step engine: many sessions' steps made in one batched model call, equal to each alone."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
import torch

from models.seq2seq import build_model
from tasks.gesture.packing import pack_steps
from tasks.learning.served_model import MotionGenerator, StepRequest, keypoints_to_features
from tasks.learning.train import model_config
from tasks.serve.engine import StepEngine
from tasks.serve.session import LISTENING, SPEAKING, Session
from tests.models.factories import VOCAB
from tests.tasks.learning.test_served_model import _generator, _person
from tests.tasks.serve.test_session import session, word


@pytest.mark.parametrize("layers", [1, 2])  # 1: the folded decoder; 2: cell by cell
@pytest.mark.parametrize("kind", ["speaking", "listening"])
def test_a_batch_of_step_requests_equals_each_request_alone(kind, layers):
    generator = _generator(kind, seed=3)
    if layers > 1:
        torch.manual_seed(3)
        generator = MotionGenerator(build_model(kind, model_config(16, num_layers=layers)),
                                    generator.vocabulary, generator.card)
    rng = np.random.default_rng(0)
    words = list(VOCAB)
    requests = []
    for i in range(9):
        n = 1 + i % 7
        k = i % (n + 1)  # listening windows may hold fewer words than steps, or none
        if kind == "speaking":
            requests.append(StepRequest(tuple(words[:n]), n))
        else:
            steps, mask = pack_steps(keypoints_to_features(_person(n * 10, seed=i), "vector"))
            requests.append(StepRequest(tuple(rng.choice(words, k)), n, steps, mask))
    batched = generator.last_steps(requests)
    alone = np.stack([generator.first_steps(r.words, r.n_steps, r.speaker_steps, r.step_mask)[-1]
                      for r in requests])
    assert batched.shape == (9, 360)
    np.testing.assert_allclose(batched, alone, atol=1e-5)
    assert np.abs(np.diff(batched, axis=0)).max() > 1e-3  # the rows differ: no mix-up


def test_sessions_stepped_together_by_the_engine_move_as_each_alone():
    """Two conversations batched in one engine get the same steps (and the same Pepper
    keys) as when each runs alone, in grid order, without a step lost or repeated."""
    scripts = {
        "a": [word("human", "hi", 0.1), word("robot", "hello", 0.9), word("robot", "you", 1.3)],
        "b": [word("robot", "big", 0.0), word("robot", "show", 0.4), word("human", "so", 1.7)],
    }

    def alone(name: str) -> list:
        s = session()
        for e in scripts[name]:
            s.accept(e, 0.0)
        steps = []
        for now in np.arange(0.0, 2.4, 0.05):
            steps += s.due(float(now) + 0.05)  # the engine plans one tick ahead
        return steps

    async def together() -> dict[str, list]:
        engine = StepEngine(tick_s=0.05)
        clock = {"now": 0.0}
        got: dict[str, list] = {"a": [], "b": []}
        sessions: dict[str, Session] = {}
        for name in scripts:
            sessions[name] = session()
            for e in scripts[name]:
                sessions[name].accept(e, 0.0)
            engine.add(sessions[name], lambda: clock["now"], got[name].extend,
                       lambda exc: pytest.fail(str(exc)))
        # drive the sessions' clock by hand: one settled tick per 0.05 s of session time
        for now in np.arange(0.0, 2.4, 0.05):
            clock["now"] = float(now)
            await engine.settle()
        engine.close()
        return got

    got = asyncio.run(together())
    for name in scripts:
        expected = alone(name)
        steps = got[name]
        assert [s.index for s in steps] == [s.index for s in expected] == list(range(len(steps)))
        for x, y in zip(steps, expected, strict=True):
            assert (x.mode, x.words) == (y.mode, y.words)
            np.testing.assert_allclose(x.keypoints, y.keypoints, atol=1e-4)
            np.testing.assert_allclose(x.key_angles, y.key_angles, atol=1e-4)
        assert any(s.mode == SPEAKING for s in steps)
    assert max(s.batch_steps for s in got["a"]) >= 2  # both sessions in one batch


def test_a_session_whose_steps_fail_is_closed_alone():
    async def run() -> tuple[list, list, int]:
        engine = StepEngine(tick_s=0.02)
        good, bad = session(), session()

        def broken(*_args: object, **_kwargs: object) -> list:
            raise RuntimeError("broken window")

        bad.plan = broken  # type: ignore[method-assign]
        got: list = []
        failures: list = []
        engine.add(good, lambda: 0.0, got.extend, failures.append)
        engine.add(bad, lambda: 0.0, got.extend, failures.append)
        await engine.settle()
        await engine.settle()
        engine.close()
        return got, failures, engine.sessions

    got, failures, left = asyncio.run(run())
    assert [str(f) for f in failures] == ["broken window"]
    assert [s.index for s in got] == [0, 1] and left == 1


def test_a_session_that_fell_behind_skips_the_steps_whose_playback_is_over():
    s = session()
    s.accept(word("robot", "hello", 0.5), 0.0)  # its step is long over at 3.0 s
    s.accept(word("robot", "you", 3.3), 0.0)
    plans = s.plan(3.0, skip_late=True)
    assert [p.index for p in plans] == [7, 8] and s.skipped == 7  # step 7 plays at 2.8-3.2 s
    assert plans[0].mode != SPEAKING and plans[0].restart  # the model restarts there
    assert plans[1].mode == SPEAKING and plans[1].words == ("you",)  # "hello" was skipped
    assert session().plan(3.0) and session().plan(3.0)[0].index == 0  # default: every step


def test_a_skipped_step_keeps_its_robot_word_in_the_turn():
    """Falling behind skips motion, not words: the step after a skipped one still sees the
    whole turn so far, and blends from the last pose played."""
    s = session()
    for text, start in (("so", 0.5), ("big", 0.9), ("show", 1.3)):  # steps 1, 2, 3
        s.accept(word("robot", text, start), 0.0)
    assert [(p.index, p.words) for p in s.plan(0.0, skip_late=True)] == [(0, ()), (1, ("so",))]
    later = s.plan(1.25, skip_late=True)  # step 2 ("big") played at 0.8-1.2 s: skipped
    assert s.skipped == 1
    assert [(p.index, p.mode, p.words) for p in later] == [
        (3, SPEAKING, ("so", "big", "show")), (4, LISTENING, ())]
    assert later[0].restart and later[0].request.n_steps == 3  # blended; step 3 of the window


def test_a_skipped_step_without_a_word_does_not_end_the_turn():
    s = session()
    s.accept(word("robot", "so", 0.5), 0.0)  # step 1
    s.accept(word("robot", "big", 1.25), 0.0)  # step 3: step 2 has no word of the robot
    assert s.plan(0.0, skip_late=True)[-1].words == ("so",)
    plans = s.plan(1.25, skip_late=True)  # step 2 skipped
    assert [(p.index, p.words) for p in plans][0] == (3, ("so", "big"))  # not ("big",)
    assert plans[0].request.n_steps == 2 and plans[0].restart  # blended after the gap
    s = session()  # a step that was made without a word does end the turn
    s.accept(word("robot", "so", 0.5), 0.0)
    s.plan(0.0, skip_late=True)
    s.plan(0.45, skip_late=True)  # step 2: listening
    s.accept(word("robot", "big", 1.25), 0.5)
    assert s.plan(0.85, skip_late=True)[0].words == ("big",)


def test_a_robot_turn_that_starts_is_made_at_once_without_the_others_batch():
    async def run() -> tuple[list, list, list, list]:
        engine = StepEngine(tick_s=30.0)  # no timer tick during the test
        a, b = session(), session()
        clock_b = {"now": 0.0}
        got_a: list = []
        got_b: list = []
        engine.add(a, lambda: 0.0, got_a.extend, lambda exc: pytest.fail(str(exc)))
        engine.add(b, lambda: clock_b["now"], got_b.extend, lambda exc: pytest.fail(str(exc)))
        await engine.settle()  # steps 0-2 of both (one step of lead, planned 0.4 s ahead)
        before = (len(got_a), len(got_b))
        clock_b["now"] = 0.8  # b's steps 3 and 4 are due too
        a.accept(word("robot", "hello", 0.5), 0.0)
        assert a.urgent
        engine.wake(urgent=True)
        for _ in range(500):
            if len(got_a) > before[0]:
                break
            await asyncio.sleep(0.01)
        after_urgent = (list(got_a[before[0]:]), list(got_b[before[1]:]))
        await engine.settle()  # a full tick: b's steps now
        engine.close()
        return *after_urgent, got_a, got_b

    urgent_a, urgent_b, got_a, got_b = asyncio.run(run())
    assert [(s.index, s.mode, s.words) for s in urgent_a] == [(3, SPEAKING, ("hello",))]
    assert urgent_b == []  # the other session waited for the full tick
    assert [s.index for s in got_b] == [0, 1, 2, 3, 4]


def test_a_robot_turn_that_starts_goes_first_when_a_batch_is_full():
    """At the batch cap, the session whose turn starts is in the first batch, whatever its
    place in the rotation; the others follow in the next ticks, none lost."""
    async def run() -> list[tuple[str, int, int]]:
        engine = StepEngine(tick_s=30.0, max_batch_steps=2)  # one session per batch
        order: list[tuple[str, int, int]] = []
        batches = iter(range(100))
        sessions = {name: session() for name in "abc"}
        sessions["c"].accept(word("robot", "hello", 0.1), 0.0)
        assert sessions["c"].urgent

        def emit(name: str):
            def take(steps: list) -> None:
                batch = next(batches)
                order.extend((name, batch, s.index) for s in steps)
            return take

        for name, s in sessions.items():
            engine.add(s, lambda: 0.0, emit(name), lambda exc: pytest.fail(str(exc)))
        for _ in range(3):
            await engine.settle()
        engine.close()
        return order

    order = asyncio.run(run())
    assert order[0][0] == "c" and order[0][2] == 0  # the robot turn first
    assert sorted({name for name, _, _ in order}) == ["a", "b", "c"]
    for name in "abc":  # steps 0-2 (one of lead, planned a step ahead), one batch each
        assert [i for n, _, i in order if n == name] == [0, 1, 2]
        assert len({b for n, b, _ in order if n == name}) == 1


def test_a_robot_turn_that_starts_while_a_full_tick_is_due_goes_alone_first():
    async def run() -> dict[str, list]:
        engine = StepEngine(tick_s=30.0)  # no timer tick during the test
        clock = {"now": 0.0}
        got: dict[str, list] = {name: [] for name in "abc"}
        sessions = {name: session() for name in "abc"}
        for name, s in sessions.items():
            engine.add(s, lambda: clock["now"], got[name].extend,
                       lambda exc: pytest.fail(str(exc)))
        await engine.settle()  # steps 0-2 of everyone
        for steps in got.values():
            steps.clear()
        sessions["c"].accept(word("robot", "hello", 1.3), 0.0)  # step 3: a turn starts
        assert sessions["c"].urgent
        clock["now"] = 1.0  # everyone's steps 3 and 4 are due as well
        engine.wake()
        engine.wake(urgent=True)
        await engine.settle()
        engine.close()
        return got

    got = asyncio.run(run())
    first = got["c"][0]
    assert (first.index, first.mode, first.words) == (3, SPEAKING, ("hello",))
    assert [s.index for s in got["c"]] == [3, 4]  # its due steps, in one batch of its own
    assert {s.batch_steps for s in got["c"]} == {2}  # without the others' steps
    assert [s.index for s in got["a"]] == [3, 4] and got["a"][0].batch_steps == 4  # a and b
