helixcosim run thick_oil.toml --inprocess --quiet --out results/thick-oil
