# the system itself, in closed loop beside its open-loop twin (writes metrics.json and plots)
PYTHONPATH=. helixcosim closed-loop line --controller my_controller:proportional --stop 0.5 --quiet --out results/cl-p
# the unit class in a scenario
PYTHONPATH=. helixcosim run p_line.toml --inprocess --quiet --out results/p-line
