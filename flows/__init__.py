"""gesturebot flows: composition of tasks only (STYLE.md rule 1)."""
