"""The Synth Show: a generated talk show with known ground truth (docs/design.md "The Synth Show").

Public API (stable; flows/demo.py and the tests build on it):

* `SynthShowConfig` - what a show is (name, episodes, seed, durations, video format, voices).
* `generate_episode(config, index, out_dir, workers=2) -> EpisodeFiles` - render one episode
  (mp4, vtt, host enrollment wav, truth.json + truth_arrays.npz) into out_dir/<video_id>/.
* `generate_show(config, out_dir, workers=2) -> list[EpisodeFiles]` - every episode; an episode
  whose files exist and match its config hash is not regenerated.
* `generate_truth(config, index) -> EpisodeTruth` - the fast path: the ground truth without
  rendering (speech, turns, words, gesture events, joints); `generate_truths` for many.
* `write_ground_truth_tables(episodes, settings, show=None)` - write `clips`, `words`, `poses`
  (source='ground_truth') from truths or episode folders; `write_show_ground_truth(config,
  settings)` does both for a whole show.
* Prefect tasks: `generate_synth_show`, `write_synth_ground_truth` (tasks/sources/synth_show/
  stage.py).

The gesture grammar is documented in `grammar.py`, the joint representation in
`ground_truth.py`, the mannequin's frames in `body.py`.
"""

from tasks.sources.synth_show.config import SynthShowConfig
from tasks.sources.synth_show.episode import EpisodeFiles, generate_episode, generate_show
from tasks.sources.synth_show.ground_truth import (
    EpisodeTruth,
    generate_truth,
    generate_truths,
    read_truth,
)
from tasks.sources.synth_show.tables import write_ground_truth_tables, write_show_ground_truth

__all__ = [
    "EpisodeFiles",
    "EpisodeTruth",
    "SynthShowConfig",
    "generate_episode",
    "generate_show",
    "generate_truth",
    "generate_truths",
    "read_truth",
    "write_ground_truth_tables",
    "write_show_ground_truth",
]
