# The rest of the paper's comparison (issue 24): RODE, LDSA and RiskQ, 2 seeds each, default config (the paper's
# behaviour, the releases' SMAC hyperparameters), at the 1M experiment's budget. Two-seed rows, no CI. MASER's seed
# 1 is maser_seed1.yaml: its seed 0 is committed (trained at ed42a44), so a grid over 0..1 would train it again.
tasks: surcomb4
methods: [rode, ldsa, riskq]
seeds: 0..1
t_max: 1000000
