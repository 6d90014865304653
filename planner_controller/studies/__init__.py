"""Many runs: the gain tuner, sweeps, the thesis's experiments (on Dask) and their reports. It imports flight/ and
below, never the command line.
"""
