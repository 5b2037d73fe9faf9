"""The MuJoCo digital twin, implementing the same device interfaces as ``drivers``."""
