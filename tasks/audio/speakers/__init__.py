"""Speaker-change segmentation: cut a video's audio at every change of speaker (paper IV-A).

silero-vad finds speech, resemblyzer embeds sliding windows of it at each window length (two by
default), spectral clustering splits each length's windows into two voices, the lengths' votes
are averaged (a long window that straddles a change of speaker, by the short windows' verdict,
keeps no vote), a two-state Viterbi pass smooths the labels in time, and each change of speaker
is cut in the deepest pause near it (a change with no pause: both sides of it dropped as
overlap; loud sound that is not speech, cut out). The host is the cluster closest to the host's
enrollment embedding; windows close to neither voice are a third voice ("other") and their clips
are dropped with a reason. docs/design.md "Speaker change" has the measured study behind the
choices.

The package, one job per module:

- `config`: `SegmentationConfig`, the manifest's `[segmentation]` settings;
- `embedders`: the VAD and speaker-embedder interfaces and their real models;
- `speech`: speech regions, embedding windows, pauses;
- `clustering`: the voices of a video from its windows, the host named, Viterbi smoothing;
- `turns`: labelled frames grouped into turns and cut in pauses;
- `enrollment`: the host's voice from an enrollment sample;
- `segment`: the whole method on one signal (`segment_audio`);
- `stage`: the Prefect task `segment_speakers` and the `clips` rows;
- `scoring`: label accuracy and boundary precision/recall against a reference.
"""

from tasks.audio.speakers.clustering import (
    HOST_NOT_FOUND,
    MORE_VOICES,
    ONE_VOICE,
    Voices,
    count_voices,
    find_voices,
    guest_role,
    overlap_add,
    pure_windows,
    viterbi,
    viterbi_two_states,
)
from tasks.audio.speakers.config import SAMPLE_RATE, SegmentationConfig
from tasks.audio.speakers.embedders import (
    EMBEDDERS,
    CamPlusPlusEmbedder,
    ResemblyzerEmbedder,
    SileroVAD,
    SpeakerEmbedder,
    SpeakerModels,
    VoiceActivityDetector,
    shared_models,
)
from tasks.audio.speakers.enrollment import embed_enrollment, load_enrollment
from tasks.audio.speakers.scoring import (
    ReferenceTurn,
    SegmentationScore,
    read_rttm,
    reference_changes,
    score_segmentation,
)
from tasks.audio.speakers.segment import Segmentation, segment_audio, segment_signal
from tasks.audio.speakers.speech import (
    loud_non_speech,
    quietest_point,
    speech_regions,
    window_spans,
)
from tasks.audio.speakers.stage import (
    DROP_NON_SPEECH,
    DROP_OTHER,
    DROP_OVERLAP,
    clip_id,
    clip_rows,
    remove_clips,
    segment_speakers,
    segment_video,
    write_clips,
)
from tasks.audio.speakers.turns import NON_SPEECH, OVERLAP, Turn, turns_from_frames

__all__ = [
    "DROP_NON_SPEECH", "DROP_OTHER", "DROP_OVERLAP", "HOST_NOT_FOUND", "MORE_VOICES",
    "NON_SPEECH", "ONE_VOICE", "OVERLAP", "SAMPLE_RATE", "ReferenceTurn",
    "EMBEDDERS", "CamPlusPlusEmbedder", "ResemblyzerEmbedder", "SegmentationConfig",
    "Segmentation", "SegmentationScore", "SileroVAD",
    "SpeakerEmbedder", "SpeakerModels", "Turn", "VoiceActivityDetector", "Voices", "clip_id",
    "clip_rows", "count_voices", "embed_enrollment", "find_voices", "guest_role",
    "load_enrollment", "loud_non_speech", "overlap_add", "pure_windows", "quietest_point",
    "read_rttm",
    "reference_changes", "remove_clips", "score_segmentation", "segment_audio",
    "segment_signal", "segment_speakers", "segment_video", "shared_models", "speech_regions",
    "turns_from_frames", "viterbi", "viterbi_two_states", "window_spans", "write_clips",
]
