"""Routes of the browser pages in ``webui/`` (static files; their scripts call the API)."""
