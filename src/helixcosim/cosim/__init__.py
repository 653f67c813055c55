"""Co-simulation: a scenario (TOML) read and checked, FMUs built, units loaded and stepped by the
master, their outcomes read, results recorded and exported (FMI 2 / FMI 3 / native C / SSP)."""
