"""The tutor queue: first come, first served matching of tutors onto idle robots."""
