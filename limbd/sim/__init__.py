"""Hardware-free stand-ins: a synthetic walker with ground truth, an IMU model, the Xbus Master emulator."""
