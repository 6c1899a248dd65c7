"""gesturebot flows: composition of tasks only (docs/architecture.md, rule 1)."""
