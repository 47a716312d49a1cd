"""The names of the study's objectives (rtctl.study.study.score computes them), apart from the
study so that `rtctl tune`'s parser lists them without loading the simulator's kernels."""

OBJECTIVES = ("worst", "mean-clipped")
MEAN_CLIP = 1.0      # mean-clipped: each run's worst margin clipped to [-1, 1] before the mean
