"""Training datasets built from episode files: velocity normalization (`vn_dataset`), the job
body that reads the episodes from the database and publishes (`vn_job`), atomic publication
(`publish`), the parquet layout (`parquet_io`), the per-frame arrays (`training_arrays`),
subtask and reward labels per frame (`frame_labels`), who drove each frame
(`corrections`), normalization statistics (`stats`), the report figure (`report`) and the
arrays a trainer reads (`training_view`)."""
