"""The application layer: the `gvhc` command line and the demo, over everything else."""
