"""The reward jobs: R and per-frame reward tracks from labels (``rewards``), and the batch
Bradley–Terry re-fit of a task's ratings (``rating_refit``)."""
