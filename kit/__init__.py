"""Domain-free helpers: errors, pagination, the Redis connection."""
