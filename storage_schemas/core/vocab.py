"""The project's vocabularies, defined once: every table, stage and test imports them from here.

Roles follow the paper's talk-show setting (IV-A): one fixed host, and the guest they talk to.
"""

from __future__ import annotations

# Who a person is in a two-person clip (paper IV-A): the fixed host and the guest.
HOST = "host"
GUEST = "guest"
ROLES: tuple[str, ...] = (HOST, GUEST)

# Who speaks in a speaker turn (`clips.speaker`): a role, or a voice that is neither.
OTHER = "other"
SPEAKERS: tuple[str, ...] = (*ROLES, OTHER)

# The two models (paper V): the listener's feedback and the speaker's gestures.
LISTENING = "listening"
SPEAKING = "speaking"
KINDS: tuple[str, ...] = (LISTENING, SPEAKING)

# Keypoint normalisation methods (paper IV-E).
INDIVIDUAL = "individual"
GLOBAL = "global"
VECTOR = "vector"
METHODS: tuple[str, ...] = (INDIVIDUAL, GLOBAL, VECTOR)

# Whose motion a model learns (paper Table III): the host's, the guests', or both.
BOTH = "both"
LEARNING_TARGETS: tuple[str, ...] = (*ROLES, BOTH)

# Dataset splits, assigned per video so no video leaks across them.
TRAIN = "train"
VAL = "val"
TEST = "test"
SPLITS: tuple[str, ...] = (TRAIN, VAL, TEST)
