"""Dialogue templates: vocabulary size, turn structure, speakable text."""

from __future__ import annotations

import numpy as np

from tasks.sources.synth_show import dialogue, grammar


def test_vocabulary_is_varied_and_covers_the_grammar_triggers() -> None:
    words = dialogue.vocabulary()
    assert len(words) >= 300
    for needed in ("i", "my", "you", "your", "huge", "little", "no", "yes", "hundred", "never"):
        assert needed in words or any(needed in w.split() for w in words)


def test_turns_alternate_and_mix_sentence_kinds() -> None:
    plans = dialogue.plan_turns(60, np.random.default_rng(0))
    assert [p.speaker for p in plans[:4]] == ["host", "guest", "host", "guest"]
    sentences = [s for p in plans for s in p.sentences]
    assert all(s.isascii() and not any(ch.isdigit() for ch in s) for s in sentences)
    assert all("'" not in s for s in sentences)  # no contractions: one espeak word per token
    host_questions = np.mean([s.endswith("?") for p in plans if p.speaker == "host"
                              for s in p.sentences])
    guest_questions = np.mean([s.endswith("?") for p in plans if p.speaker == "guest"
                               for s in p.sentences])
    assert host_questions > 2 * guest_questions > 0  # the host interviews, the guest tells
    tokens = {t.strip(",.?!") for s in sentences for t in s.split()}
    assert tokens & grammar.SELF_WORDS and tokens & grammar.YOU_WORDS
    assert tokens & grammar.BIG_WORDS and tokens & grammar.NEGATION_WORDS


def test_plans_are_a_function_of_the_seed() -> None:
    a = dialogue.plan_turns(10, np.random.default_rng(5))
    b = dialogue.plan_turns(10, np.random.default_rng(5))
    c = dialogue.plan_turns(10, np.random.default_rng(6))
    assert a == b and a != c
