"""Machinery every stage shares: the cache contract, the MLflow store, the train/val/test split."""
