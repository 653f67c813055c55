"""Studies of many runs: the engine (process pools, a Dask cluster), sweeps, checkpoints and
resume, tangent sensitivities, global sensitivity analysis, designs and robustness."""
