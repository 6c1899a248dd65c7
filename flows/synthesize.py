"""Flow `synthesize`: a sentence (or a clip to listen to) -> keypoint motion from the champion
model -> avatar video + Pepper timeline + deviation report (tasks/motion/synthesize.py).

Output: ``<data root>/synthesis/<name>/`` (avatar.mp4, pepper_timeline.json, report.json).
"""

from __future__ import annotations

from prefect import flow

from flows.runtime import resolve_settings, results_under_data_root
from storage_schemas import layout
from storage_schemas.layout import validate_id
from tasks.core.naming import flow_run_name
from tasks.motion.synthesize import SynthesisConfig, SynthesisResult, build_scene, synthesize_task

DEFAULT_TEXT = "so tell me about the big show you did last week"


@flow(name="synthesize", flow_run_name=flow_run_name)
def synthesize(text: str | None = DEFAULT_TEXT, listen_to: str | None = None,
               name: str = "text", model: str = "champion", data_root: str | None = None,
               config: SynthesisConfig | None = None) -> SynthesisResult:
    """Speak `text` (speaking model) or reply to clip `listen_to` (listening model)."""
    settings = resolve_settings(data_root)
    # build_scene loads the registered model and reads the tables it needs (one scene).
    scene = build_scene(settings, text=None if listen_to else text, listen_to=listen_to,
                        model=model)
    out_dir = settings.local_path(layout.SYNTHESIS_DIR, validate_id(name, "synthesis name"))
    with results_under_data_root(settings):
        return synthesize_task(scene, str(out_dir), config)
