"""The robot's one home: its config, its assets, the MuJoCo build and the Pinocchio model of the same MJCF."""
