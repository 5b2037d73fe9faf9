"""Camera registration and contact-threshold calibration, and the calibration files."""
