"""Audio stages: decode to 16 kHz mono, who speaks when (speaker clips), words with times."""
