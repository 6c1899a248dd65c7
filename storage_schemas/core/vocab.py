"""The project's vocabularies, defined once: every table, stage and test imports them from here.

Roles follow the paper's talk-show setting (IV-A): one fixed host, and the guest they talk to.
"""

from __future__ import annotations

# Who a person is in a two-person clip (paper IV-A): the fixed host and the guest.
HOST = "host"
GUEST = "guest"
ROLES: tuple[str, ...] = (HOST, GUEST)

# With several guests (manifest `guests = N`) the speaker stage tells them apart: the guest with
# the most speech is `guest`, the next `guest2`, and so on.
MAX_GUESTS = 4
GUESTS: tuple[str, ...] = (GUEST, *(f"{GUEST}{n}" for n in range(2, MAX_GUESTS + 1)))

# Who speaks in a speaker turn (`clips.speaker`): the host, a guest, or a voice that is neither.
OTHER = "other"
SPEAKERS: tuple[str, ...] = (HOST, *GUESTS, OTHER)

# What the speaker stage says about a whole video (`segmentations.verdicts`; paper IV-A).
HOST_NOT_FOUND = "host not found"  # no voice is clearly the enrolled host's
ONE_VOICE = "one voice"  # the clustering found a single voice (a monologue, or one person)
MORE_VOICES = "more voices than the manifest says"  # third voices, dropped as `other`
VERDICTS: tuple[str, ...] = (HOST_NOT_FOUND, ONE_VOICE, MORE_VOICES)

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
