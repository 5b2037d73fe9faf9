"""The rerun view of an episode, live or replayed."""
