"""What a run leaves: the episode log, belief traces, sensor recordings, scores, reports."""
