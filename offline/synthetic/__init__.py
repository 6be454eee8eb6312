"""The synthetic benchmark: a G1 walking in a known scene, rendered, with ground truth for every stage."""
