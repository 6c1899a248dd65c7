"""Dialogue for the Synth Show: alternating host/guest turns from a small template grammar.

Each turn is a list of candidate sentences; the episode assembler keeps as many as fit the turn's
target length (1-8 s), so lengths are controlled after synthesis without resynthesising.
The vocabulary (~500 words) covers what the gesture grammar reacts to: questions, statements,
short replies, self-reference (I, my, we), address ("you", "your"), quantities and sizes,
negations and affirmations. Text is ASCII, lower-case words plus punctuation, no digits or
contractions, so every espeak-ng WORD event is exactly one caption token.

Personas: the host asks more questions and reacts; the guest tells stories about themself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from storage_schemas.core.vocab import GUESTS, HOST

FIELDS = (
    "cooking", "music", "painting", "running", "science", "comedy", "gardening", "sailing",
    "chess", "photography", "dancing", "climbing", "writing", "acting", "baking", "cycling",
    "swimming", "teaching", "farming", "fishing", "singing", "skating", "surfing", "boxing",
)
NOUNS = (
    "book", "song", "movie", "garden", "boat", "house", "car", "dog", "cat", "kitchen", "school",
    "show", "story", "idea", "plan", "trip", "cake", "guitar", "piano", "camera", "bicycle",
    "mountain", "river", "island", "festival", "contest", "restaurant", "studio", "theater",
    "record", "picture", "letter", "project", "company", "team", "concert", "market", "hotel",
    "machine", "robot", "painting", "sandwich", "tower", "bridge", "costume", "ticket", "window",
)
PLURALS = (
    "books", "songs", "movies", "cakes", "pictures", "letters", "friends", "people", "fans",
    "miles", "tickets", "stories", "shows", "records", "plants", "dogs", "chairs", "boxes",
    "emails", "cookies", "paintings", "concerts", "students", "trees", "flowers", "robots",
)
PLACES = (
    "paris", "london", "tokyo", "chicago", "texas", "canada", "mexico", "italy", "spain",
    "brazil", "alaska", "boston", "berlin", "sydney", "the beach", "the desert", "the city",
    "the mountains", "the countryside", "my hometown", "the studio", "the airport",
)
FAMILY = (
    "mother", "father", "sister", "brother", "grandmother", "grandfather", "wife", "husband",
    "daughter", "son", "uncle", "aunt", "cousin", "neighbor", "manager", "teacher", "friend",
)
VERBS = (
    "cook", "sing", "dance", "travel", "paint", "write", "build", "run", "swim", "practice",
    "play", "train", "drive", "read", "watch", "fly", "climb", "bake", "record", "perform",
)
VERBS_PAST = (
    "cooked", "sang", "danced", "traveled", "painted", "wrote", "built", "ran", "swam",
    "practiced", "played", "trained", "drove", "read", "watched", "flew", "climbed", "baked",
    "recorded", "performed", "found", "lost", "bought", "sold", "made", "broke", "won",
)
ADJECTIVES = (
    "funny", "strange", "wonderful", "scary", "beautiful", "difficult", "easy", "crazy",
    "amazing", "weird", "lovely", "terrible", "exciting", "quiet", "loud", "perfect", "special",
    "simple", "serious", "magical", "ridiculous", "incredible", "hard", "best", "worst",
)
BIG = ("big", "huge", "enormous", "massive", "giant", "whole", "entire", "wide", "tall", "long")
SMALL = ("little", "tiny", "small", "short", "narrow")
QUANTITIES = (
    "two", "three", "four", "five", "six", "seven", "eight", "ten", "twelve", "twenty", "thirty",
    "fifty", "hundreds of", "thousands of", "a hundred", "a thousand", "a million", "many",
    "lots of", "a few", "all the",
)
TIME_UNITS = ("day", "week", "month", "year", "morning", "night", "summer", "winter", "weekend")
TIME_PLURALS = ("days", "weeks", "months", "years", "hours", "minutes", "nights", "summers")
FEELINGS = ("happy", "nervous", "proud", "tired", "excited", "surprised", "scared", "lucky")

HOST_QUESTIONS = (
    "so tell me, how did you get into {field}?",
    "what was the {adj} part of {field}?",
    "how many {plurals} did you {verb} last {unit}?",
    "do you still {verb} every {unit}?",
    "is it true that you {verb_past} {quantity} {plurals}?",
    "where do you find the time for {field}?",
    "why did you decide to move to {place}?",
    "what does your {family} think about it?",
    "were you {feeling} when you {verb_past} the {noun}?",
    "can you show us how {big} the {noun} was?",
    "have you ever been to {place}?",
    "what is next for you?",
    "how long did it take you?",
    "did you really {verb} with your {family}?",
)
HOST_REACTIONS = (
    "wow, that is {adj}.",
    "i love that.",
    "that sounds {adj}.",
    "you are kidding me.",
    "i had no idea.",
    "my {family} would love that.",
    "we have {quantity} {plurals} here in the studio.",
    "i tried {field} once and it was {adj}.",
    "that is a {big} deal.",
)
GUEST_STATEMENTS = (
    "i {verb_past} {quantity} {plurals} last {unit}.",
    "my {family} always said it was {adj}.",
    "we {verb_past} to {place} with a {small} {noun}.",
    "you would not believe how {adj} it was.",
    "it took {quantity} {time_plural} to finish the {noun}.",
    "there were {quantity} people at the {noun}.",
    "the {noun} was {big}, really {big}.",
    "i never thought i would {verb} on television.",
    "honestly, i was so {feeling}.",
    "my {family} and i {verb_past} in {place}.",
    "it was just a {small} {noun} at first.",
    "i {verb} every {unit}, even in {place}.",
    "we had {quantity} {plurals} and a {small} {noun}.",
    "you know, i started {field} when i was {quantity_small}.",
    "nobody believed me, not even my {family}.",
    "i think it is the {adj} thing i have done.",
)
REPLIES = (
    "yes, exactly.",
    "no, not really.",
    "oh, absolutely.",
    "right.",
    "yeah, sure.",
    "no, never.",
    "really?",
    "i know, i know.",
    "that is true.",
    "definitely.",
    "okay.",
    "yes, of course.",
    "no way.",
    "thank you.",
)
SMALL_NUMBERS = ("five", "six", "seven", "eight", "nine", "ten", "twelve", "fifteen", "twenty")


@dataclass(frozen=True)
class TurnPlan:
    """A planned turn: its speaker and candidate sentences, in order (the first is always used)."""

    speaker: str  # "host" | "guest"
    sentences: tuple[str, ...]


def _fill(template: str, rng: np.random.Generator) -> str:
    def pick(options: tuple[str, ...]) -> str:
        return options[int(rng.integers(len(options)))]

    slots = {
        "field": FIELDS, "noun": NOUNS, "plurals": PLURALS, "place": PLACES, "family": FAMILY,
        "verb": VERBS, "verb_past": VERBS_PAST, "adj": ADJECTIVES, "big": BIG, "small": SMALL,
        "quantity": QUANTITIES, "unit": TIME_UNITS, "time_plural": TIME_PLURALS,
        "feeling": FEELINGS, "quantity_small": SMALL_NUMBERS,
    }
    return template.format(**{name: pick(options) for name, options in slots.items()})


def _sentence(speaker: str, first: bool, after_question: bool, rng: np.random.Generator) -> str:
    pick = rng.random()
    if speaker == HOST:
        if first and after_question and pick < 0.3:
            pool = REPLIES
        elif pick < 0.55:
            pool = HOST_QUESTIONS
        else:
            pool = HOST_REACTIONS
    else:
        if first and after_question and pick < 0.5:
            pool = REPLIES
        elif pick < 0.12:
            pool = HOST_QUESTIONS  # guests ask back now and then
        else:
            pool = GUEST_STATEMENTS
    return _fill(pool[int(rng.integers(len(pool)))], rng)


def plan_turns(n_turns: int, rng: np.random.Generator, max_sentences: int = 5,
               guests: int = 1) -> list[TurnPlan]:
    """`n_turns` turns (host first), each with up to `max_sentences` candidates.

    One guest: host and guest alternate. Two guests: after the host, either guest (even odds);
    after a guest, the host, or (one time in three) the other guest straight away, so both
    host-to-guest and guest-to-guest changes occur.
    """
    turns: list[TurnPlan] = []
    after_question = False
    for i in range(n_turns):
        if guests == 1:
            speaker = "host" if i % 2 == 0 else "guest"
        else:
            speaker = _next_speaker(turns[-1].speaker if turns else None, rng)
        sentences = [
            _sentence(speaker, j == 0, after_question, rng) for j in range(max_sentences)
        ]
        turns.append(TurnPlan(speaker, tuple(sentences)))
        after_question = sentences[0].endswith("?")
    return turns


def _next_speaker(previous: str | None, rng: np.random.Generator) -> str:
    """Who speaks after `previous` in a show with two guests (GUESTS[:2])."""
    first, second = GUESTS[:2]
    if previous is None:
        return HOST
    if previous == HOST:
        return first if rng.random() < 0.5 else second
    if rng.random() < 1 / 3:
        return second if previous == first else first
    return HOST


def vocabulary() -> set[str]:
    """Every word the templates can produce (for tests and for sizing the Word2Vec corpus)."""
    pools = (FIELDS, NOUNS, PLURALS, PLACES, FAMILY, VERBS, VERBS_PAST, ADJECTIVES, BIG, SMALL,
             QUANTITIES, TIME_UNITS, TIME_PLURALS, FEELINGS, SMALL_NUMBERS, HOST_QUESTIONS,
             HOST_REACTIONS, GUEST_STATEMENTS, REPLIES)
    words: set[str] = set()
    for pool in pools:
        for text in pool:
            for token in text.replace("{", " {").split():
                if "{" not in token:
                    words.add(token.strip(",.?!"))
    words.discard("")
    return words


ENROLLMENT_TEXT = (
    "good evening and welcome to the show. my name is your host, and tonight we have a "
    "wonderful guest with a story about music, travel and a very big dog. before we start, "
    "let me thank everybody in the studio audience for coming out on such a cold night."
)
