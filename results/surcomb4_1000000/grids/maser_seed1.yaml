# MASER's second seed (issue 24), beside its seed 0 (committed, trained at ed42a44); as later_baselines_seeds01.yaml.
tasks: surcomb4
methods: [maser]
seeds: 1
t_max: 1000000
