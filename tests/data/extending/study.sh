# a sweep: the [sweep] grid of oil_sweep.toml, one run per point (here one after the other)
helixcosim run oil_sweep.toml --inprocess --workers 1 --quiet --out results/thick-oil-sweep
# a global study over the same scenario: Morris screening of two parameters, 2 trajectories (6 runs)
helixcosim gsa thick_oil.toml --method morris --params actuator.f=2:4,plant.eta1=5:10 --n 2 --stop 0.5 --t-skip 0.2 --workers 1 --inprocess --quiet --out results/gsa-thick-oil
