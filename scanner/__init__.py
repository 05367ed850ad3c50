"""scanner: the underwater laser scanner alone: optics, the sensor model, cone fitting
and the lookup table, triangulation, simulated scans and images, line detection, the
scanner system and the calibration. It sees meshes and poses, never a robot model. See
docs/architecture.md and scanner/README.md."""
