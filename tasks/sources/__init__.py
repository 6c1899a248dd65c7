"""Where videos come from: show manifests, downloads (yt-dlp) and the generated Synth Show."""
