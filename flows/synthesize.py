"""Flow `synthesize`: a sentence (or a clip to listen to) -> keypoint motion from the champion
model -> avatar video + Pepper timeline + deviation report (tasks/motion/), logged to the model's
MLflow run and summarised in a Prefect artifact.

Output: ``<data root>/synthesis/<name>/`` (avatar.mp4, pepper_timeline.json, report.json).
"""

from __future__ import annotations

from prefect import flow

from flows.runtime import resolve_settings, results_under_data_root
from storage_schemas.core.vocab import LISTENING, SPEAKING
from tasks.core.naming import flow_run_name
from tasks.motion.champion import load_model
from tasks.motion.publish import publish_synthesis
from tasks.motion.scenes import listen_scene_task, text_scene_task
from tasks.motion.synthesize import SynthesisConfig, SynthesisResult, synthesize_task

DEFAULT_TEXT = "so tell me about the big show you did last week"


@flow(name="synthesize", flow_run_name=flow_run_name)
def synthesize(text: str | None = DEFAULT_TEXT, listen_to: str | None = None,
               name: str = "text", model: str = "champion", data_root: str | None = None,
               config: SynthesisConfig | None = None) -> SynthesisResult:
    """Speak `text` (speaking model) or reply to clip `listen_to` (listening model)."""
    settings = resolve_settings(data_root)
    with results_under_data_root(settings):
        loaded = load_model(settings, LISTENING if listen_to else SPEAKING, model)
        scene = listen_scene_task(settings, listen_to, loaded) if listen_to else \
            text_scene_task(text or DEFAULT_TEXT, loaded)
        result = synthesize_task(scene, settings, name, config)
        publish_synthesis(settings, scene, loaded, name, result)
        return result
