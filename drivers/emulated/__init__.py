"""Emulated protocol peers for the real drivers: the devices' exact byte protocols on
pseudo-terminals and sockets, so tests, benchmarks and ``--backend emulated`` exercise the real
driver code without hardware. What the emulated devices measure comes from a plant (a simple
kinematic model here, or the MuJoCo twin through ``sim_twin.lab_peers``)."""
