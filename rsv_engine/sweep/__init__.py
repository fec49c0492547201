"""Many runs: parameter sweeps, their plots, the Dask cluster, dock planning."""
