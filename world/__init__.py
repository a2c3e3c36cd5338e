"""The emulated world: rover kinematics, relative-position sensors, the step clock."""
