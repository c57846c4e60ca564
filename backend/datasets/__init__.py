"""Training datasets built by jobs (velocity normalization), stored under the artifacts dir."""
