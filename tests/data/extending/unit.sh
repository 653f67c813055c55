# this folder on the import path, so that python:spin_unit:SpinRamp imports
PYTHONPATH=. helixcosim run spin_ramp.toml --inprocess --quiet --out results/spin-ramp
