"""The lab: its typed config, its devices, the bring-up check, calibration and the virtual lab."""
