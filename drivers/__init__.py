"""Device interfaces and the real devices (UR5, Robotiq 2F-140, FT300, Arduino FSR, RealSense)."""
