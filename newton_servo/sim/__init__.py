"""The simulated task: the USD scene and its edits, the Newton model of N worlds, perception (state in, cue out),
the kernels' parameter bundles, and the vectorised environment with its Gymnasium front ends."""
