"""Episode videos: cameras rendered offscreen from recorded states, encoded to MP4."""
