"""Pure per-sample computation: orientation, stance and gait phases, ZUPT trajectory, strides, chain."""
