"""The legacy Xsens MT / Xbus Master binary protocol, sans-IO: bytes in, frames and messages out."""
