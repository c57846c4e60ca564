"""The admin dashboard's API: one overview of the factory now, and its throughput over time."""
