"""The mathematics: SE(2), the transverse function, the lane kernels, the sensor model, expressions."""
