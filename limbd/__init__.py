"""limbd: Xsens MTx sensors on an Xbus Master -> live lower-limb poses on Zenoh, sessions in MCAP."""

__version__ = "0.1.0"
