# gesturebot deployments (Prefect 3). Register them with the server running:
#   python -m flows.services deploy      (= prefect --no-prompt deploy --all --prefect-file infra/prefect.yaml)
# Run one and watch it:
#   prefect deployment run build-dataset/synth --watch
# Every deployment runs on the `process` work pool `gesturebot`: start a worker with
#   python -m flows.services worker
# The worker's environment (GESTUREBOT_DATA, PREFECT_RESULTS_LOCAL_STORAGE_PATH, the offline
# settings, GESTUREBOT_TASK_RUNNER=dask for a cluster) reaches every flow-run process it starts.
name: gesturebot
prefect-version: 3.9.4

# Portable: no path of the deploying machine is stored. Each worker runs the flows of the
# gesturebot installed in its own environment (module entrypoints below); the pull step changes
# into that installation's project folder, where the manifests (infra/shows/) live.
build: null
push: null
pull:
  - flows.deployment_steps.use_installed_project: {}

definitions:
  work_pool: &pool
    name: gesturebot
    work_queue_name: default
    job_variables: {}

deployments:
  # One dataset build per example show (manifests in infra/shows/).
  - name: ellen
    entrypoint: flows.build_dataset.build_dataset
    description: Build every table for The Ellen Show example (downloads from YouTube).
    tags: [dataset, ellen]
    parameters:
      manifest: infra/shows/ellen.toml
    work_pool: *pool
  - name: fallon
    entrypoint: flows.build_dataset.build_dataset
    description: Build every table for The Tonight Show example (downloads from YouTube).
    tags: [dataset, fallon]
    parameters:
      manifest: infra/shows/fallon.toml
    work_pool: *pool
  - name: synth
    entrypoint: flows.build_dataset.build_dataset
    description: Build every table for the generated Synth Show (offline).
    tags: [dataset, synth]
    parameters:
      manifest: infra/shows/synth.toml
    work_pool: *pool

  # Training settings come from the show's manifest ([train]), as for build and retrain; run
  # another show with `--param manifest=infra/shows/<show>.toml`.
  - name: default
    entrypoint: flows.train.train
    description: Train the listening and speaking models of a show with its manifest's [train] settings.
    tags: [train]
    parameters:
      manifest: infra/shows/synth.toml
    work_pool: *pool

  - name: default
    entrypoint: flows.evaluate.evaluate
    description: Train (cached) and evaluate the models of a show with its manifest's [train] settings; log the paper's tables to MLflow.
    tags: [evaluate]
    parameters:
      manifest: infra/shows/synth.toml
    work_pool: *pool

  - name: default
    entrypoint: flows.synthesize.synthesize
    description: Text (+ speaker motion) -> keypoints -> avatar video and Pepper timeline.
    tags: [synthesize]
    work_pool: *pool

  # Weekly: incremental build of the Synth Show, train, evaluate, promote only when better.
  - name: weekly
    entrypoint: flows.retrain.retrain
    description: Incremental build + train + evaluate; promotes the champion only when better.
    tags: [retrain]
    parameters:
      manifest: infra/shows/synth.toml
    schedules:
      - cron: "0 3 * * 0"
        timezone: UTC
        active: true
    work_pool: *pool
