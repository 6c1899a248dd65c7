"""Video sources that are not downloads: the generated Synth Show (`tasks.sources.synth_show`)."""
