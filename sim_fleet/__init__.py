"""Headless simulated Sonny robots: model, control, tasks, fleet shard and episode recorder."""
