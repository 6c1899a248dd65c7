"""The gesture grammar: which rule fires on what, and that the body really moves."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tasks.sources.synth_show import grammar
from tasks.sources.synth_show.body import body_points, channel, draw_scene

FPS = 25.0


def _words(speaker: str, turn: int, sentence: str, start: float, step: float = 0.3,
           sentence_index: int = 0) -> list[grammar.Word]:
    tokens = sentence.rstrip("?.").split()
    return [grammar.Word(t, t, start + i * step, start + i * step + 0.25, speaker, turn,
                         sentence_index, i == len(tokens) - 1, sentence.endswith("?"))
            for i, t in enumerate(tokens)]


def _certain(personas: dict[str, grammar.Persona]) -> dict[str, grammar.Persona]:
    """Personas whose probabilistic rules always fire (and no audience glances)."""
    return {r: dataclasses.replace(p, beat_prob=1.0, nod_prob=1.0, mirror_prob=1.0,
                                   glance_prob=0.0, jitter_s=0.0)
            for r, p in personas.items()}


@pytest.fixture
def personas() -> dict[str, grammar.Persona]:
    return _certain(grammar.draw_personas(np.random.default_rng(0)))


def _by_rule(events: list[grammar.GestureEvent]) -> dict[str, list[grammar.GestureEvent]]:
    out: dict[str, list[grammar.GestureEvent]] = {}
    for e in events:
        out.setdefault(e.rule, []).append(e)
    return out


def test_word_classes_trigger_their_speaker_rules(personas) -> None:
    words = _words("guest", 0, "my dog was huge", 1.0, step=1.2)
    turns = [grammar.Turn(0, "guest", 1.0, words[-1].end_s)]
    rules = _by_rule(grammar.plan_events(turns, words, personas, np.random.default_rng(1)))
    (touch,) = rules["self_touch"]
    assert (touch.role, touch.trigger, touch.word_index) == ("guest", "my", 0)
    # The stroke peaks just after the word's onset: the attack starts before it.
    assert touch.start_s == pytest.approx(1.0 + 0.08 - grammar.POSES["self_touch"].attack)
    (wide,) = rules["arms_wide"]
    assert wide.trigger == "huge" and wide.role == "guest"
    # mirror_prob = 1: the host copies both the self-touch and the spread arms
    assert [(m.role, m.reacting_to, m.trigger) for m in rules["mirror"]] == [
        ("host", "guest", "my"), ("host", "guest", "huge")]
    lag = rules["mirror"][1].start_s - wide.start_s
    assert 0.5 <= lag <= 1.0
    assert "lean_in" in rules and rules["lean_in"][0].role == "guest"


def test_questions_pauses_and_negations(personas) -> None:
    words = (_words("host", 0, "do you cook?", 0.5, sentence_index=0)
             + _words("guest", 1, "no never", 2.5, step=0.5, sentence_index=1))
    turns = [grammar.Turn(0, "host", 0.5, words[2].end_s),
             grammar.Turn(1, "guest", 2.5, words[-1].end_s)]
    rules = _by_rule(grammar.plan_events(turns, words, personas, np.random.default_rng(2)))
    assert rules["point_you"][0].trigger == "you"
    (palms,) = rules["palms_up"]
    assert palms.trigger == "cook" and palms.role == "host"
    (attend,) = rules["attend_lean"]
    assert attend.role == "guest" and attend.reacting_to == "host"
    assert {e.trigger for e in rules["head_shake"]} == {"no", "never"}
    nods = [e for e in rules["listener_nod"] if e.role == "host"]
    # the guest's 0.25 s pause after "no" and the sentence end after "never"
    assert [e.trigger for e in nods] == ["no", "never"]
    assert nods[0].start_s > words[3].end_s  # a listener nods after the pause begins


def test_a_pose_gesture_moves_the_body_and_returns(personas) -> None:
    words = _words("host", 0, "i", 2.0)
    turns = [grammar.Turn(0, "host", 2.0, 2.25)]
    events = grammar.plan_events(turns, words, personas, np.random.default_rng(3))
    (touch,) = [e for e in events if e.rule == "self_touch"]
    n = int(5 * FPS)
    mouth = {r: np.zeros(n) for r in ("host", "guest")}
    scene = draw_scene(np.random.default_rng(0), 640, 360, 600.0)
    signs = {r: scene.person(r).partner_sign for r in ("host", "guest")}
    channels = grammar.animate(events, turns, words, personas, signs, mouth, n, FPS,
                               np.random.default_rng(4))
    points = body_points(scene.host, channels["host"])
    hand = points[f"{personas['host'].dominant}_wrist"]
    chest = points["shoulder_mid"] * 0.75 + points["waist"] * 0.25
    distance = np.linalg.norm(hand - chest, axis=1)
    peak = int((touch.start_s + grammar.POSES["self_touch"].attack + 0.1) * FPS)
    assert distance[peak] < 0.6 * distance[0]  # the hand came to the chest
    assert distance[-1] == pytest.approx(distance[0], rel=0.1)  # and went back to rest


def test_nods_move_the_head(personas) -> None:
    event = grammar.GestureEvent("guest", "listener_nod", 1.0, 1.7, 0.2, "x", 0, "host")
    t = np.arange(int(3 * FPS)) / FPS
    pose = np.zeros((len(t), len(grammar.rest_pose())))
    grammar._apply_event(pose, event, personas["guest"], 1.0, t)
    pitch = pose[:, channel("head_pitch")]
    assert pitch[t < 1.0].max() == 0.0 and pitch[t > 1.7].max() == 0.0
    assert pitch.max() > 0.1


def test_every_rule_is_documented() -> None:
    for rule in grammar.RULES:
        assert f"``{rule}``" in grammar.__doc__
