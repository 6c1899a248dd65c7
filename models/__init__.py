"""gesturebot models: pure torch (no I/O, no MLflow, no Prefect)."""
