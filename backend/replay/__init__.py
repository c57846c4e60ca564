"""Episode replay in the browser: the workcell model and compact recorded payloads."""
