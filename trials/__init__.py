"""Trial protocols on the device interfaces, episode logs, reports and the ``dagrd`` CLI."""
