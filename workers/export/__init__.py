"""Writing built datasets in the layouts other tools read (`workers.export.lerobot`)."""
