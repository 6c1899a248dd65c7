"""Where a synthesis can be seen: its files in the model's MLflow run, a Prefect summary."""

from __future__ import annotations

from dataclasses import dataclass

from prefect import task
from prefect.artifacts import create_link_artifact, create_markdown_artifact
from prefect.cache_policies import NO_CACHE

from storage_schemas import layout
from storage_schemas.core.settings import Settings
from tasks.core import mlflow_store
from tasks.motion.champion import RegisteredModel
from tasks.motion.scene import Scene
from tasks.motion.synthesize import SynthesisResult

# The run's artifact folder is named like the data-root folder of the same outputs.
ARTIFACT_DIR = layout.SYNTHESIS_DIR


@dataclass(frozen=True)
class PublishedSynthesis:
    """Where the synthesis was logged: the MLflow run, its artifact folder and UI address."""

    run_id: str
    artifact_path: str  # inside the run: synthesis/<name>
    url: str  # the run in the MLflow UI


def log_synthesis(settings: Settings, model: RegisteredModel, name: str,
                  result: SynthesisResult) -> PublishedSynthesis:
    """Log the avatar video, timeline and report as artifacts of the model's training run."""
    mlflow_store.configure(settings)
    path = f"{ARTIFACT_DIR}/{name}"
    client = mlflow_store.client(settings)
    for file in (result.video, result.timeline, result.report):
        client.log_artifact(model.run_id, str(file), path)
    run = client.get_run(model.run_id)
    return PublishedSynthesis(model.run_id, path,
                              mlflow_store.run_url(settings, run.info.experiment_id,
                                                   model.run_id))


def summary_markdown(scene: Scene, model: RegisteredModel, result: SynthesisResult,
                     published: PublishedSynthesis | None) -> str:
    lines = [f"# synthesize: {scene.name}", "", f"- model: {model.label} ({model.kind}, "
             f"{model.method} normalisation, show {model.show})",
             f"- words: {scene.text or '-'}", f"- frames: {result.n_frames}",
             f"- avatar video: `{result.video}`" + (" (with speech)" if result.has_speech
                                                     else ""),
             f"- Pepper timeline: `{result.timeline}`", f"- report: `{result.report}`"]
    if published is not None:
        lines.append(f"- MLflow: [run {published.run_id[:8]}]({published.url}), artifacts "
                     f"`{published.artifact_path}/`")
    for error in result.key_rate_errors:
        lines.append(f"- key frames 1/{error.key_every}: arm error vs every frame "
                     f"{error.mean_vs_full_rate:.2f} deg mean")
    return "\n".join(lines) + "\n"


@task(name="publish_synthesis", retries=2, retry_delay_seconds=[1, 5], cache_policy=NO_CACHE)
def publish_synthesis(settings: Settings, scene: Scene, model: RegisteredModel, name: str,
                      result: SynthesisResult) -> PublishedSynthesis | None:
    """Log the files to the model's MLflow run and write the flow's summary artifact."""
    published = log_synthesis(settings, model, name, result) if model.run_id else None
    create_markdown_artifact(key="synthesize-summary",
                             markdown=summary_markdown(scene, model, result, published),
                             description=f"synthesize {name}: files, model, MLflow run")
    if published is not None:
        create_link_artifact(key=mlflow_store.artifact_key(f"synthesis-{name}"),
                             link=published.url, link_text=f"{name}: avatar video in MLflow",
                             description=f"{published.artifact_path}/ of run {published.run_id}")
    return published
