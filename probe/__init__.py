"""`gvhc probe`: where a robot's actuators and delays sit against the simulator (hanging, small safe
excitations, the same sequence replayed in MuJoCo, fits per joint, a robot-config delta)."""
