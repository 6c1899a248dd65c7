"""The leaf of the project: errors, settings, the skeleton and the shared vocabularies.

Nothing here imports any other gesturebot module (an import-linter contract checks it), so every
layer (models aside, which is pure torch) can build on it.
"""
