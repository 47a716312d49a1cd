"""Many runs: scenarios, the comparison study and its criteria, the executors that
spread runs over processes or a cluster, the robust tuning, the figures.
"""
