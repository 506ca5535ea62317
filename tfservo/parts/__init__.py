"""The parts a run is made of: cameras, vision, estimators, calibration, controllers, motions, faults, worlds."""
