"""Write the sound of a built Synth Show's fast-mode episodes, for the prosody benchmark.

The fast ground-truth mode (`write_synth_ground_truth`) speaks every episode's script to lay its
words on the time line but renders no video, so the pipeline decodes no sound for it
(`<data root>/media/<show>/<video_id>/audio-16k.npy` exists for the rendered episodes only),
and a prosody-input model (`model_config(prosody=True)`, tasks/learning/prosody.py) sees "sound
unknown" in those windows. This script speaks each such episode again with the same seed
(`generate_truth`: the same voices, sentences and timing), checks that its words equal the
episode's `truth.json` to the millisecond (else the episode is skipped and said so), and saves
the speech resampled to 16 kHz where the decoder would have put it. It changes no table: only a
prosody-input model reads these files.

    GESTUREBOT_DATA=<data root> .venv/bin/python tests/benchmarks/synth_fast_audio.py \
        [--show synth] [--min-duration 20] [--max-duration 30] [--limit N]

The durations are the fast show's (flows/demo.py: GESTUREBOT_DEMO_EPISODE_S and 1.5 times it).
Prints `RESULT fast_audio_written=<n>` and the seconds it took.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.signal import resample_poly

from storage_schemas import layout
from storage_schemas.core.settings import Settings
from tasks.audio.decode import AUDIO_FILE, SAMPLE_RATE
from tasks.sources.synth_show import SynthShowConfig
from tasks.sources.synth_show.ground_truth import generate_truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--show", default="synth")
    parser.add_argument("--min-duration", type=float, default=20.0)
    parser.add_argument("--max-duration", type=float, default=30.0)
    parser.add_argument("--limit", type=int, default=None, help="at most this many episodes")
    args = parser.parse_args()
    settings = Settings.from_env()
    started = time.monotonic()
    written = skipped = 0
    for folder in sorted(Path(layout.synth_dir(settings, args.show)).iterdir()):
        truth_path = folder / layout.SYNTH_TRUTH_FILE
        target = Path(layout.media_dir(settings, args.show, folder.name)) / AUDIO_FILE
        if not truth_path.is_file() or target.exists():
            continue  # a rendered episode: its sound was decoded from its video
        if args.limit is not None and written + skipped >= args.limit:
            break
        truth = json.loads(truth_path.read_text())
        seed = int(folder.name.rsplit("-e", 1)[0].rsplit("-", 1)[1])
        config = SynthShowConfig(show=args.show, n_episodes=truth["index"] + 1, seed=seed,
                                 min_duration_s=args.min_duration,
                                 max_duration_s=args.max_duration)
        spoken = generate_truth(config, truth["index"])
        if [asdict(w) for w in spoken.words] != truth["words"]:
            print(f"{folder.name}: spoken again its words differ from truth.json (another "
                  "config or code): skipped", flush=True)
            skipped += 1
            continue
        audio = resample_poly(spoken.audio.astype(np.float64), SAMPLE_RATE,
                              spoken.sample_rate).astype(np.float32)
        target.parent.mkdir(parents=True, exist_ok=True)
        temp = target.with_suffix(".tmp.npy")
        np.save(temp, audio)
        temp.replace(target)
        written += 1
        print(f"{folder.name}: {len(audio) / SAMPLE_RATE:.1f} s", flush=True)
    print(f"RESULT fast_audio_written={written}")
    print(f"RESULT fast_audio_skipped={skipped}")
    print(f"RESULT fast_audio_s={time.monotonic() - started:.1f}")


if __name__ == "__main__":
    main()
