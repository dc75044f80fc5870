# QPLEX (paper preset) on surcomb4 to 3M env steps (issue 25; trained afresh: the 1M checkpoints were not kept).
tasks: surcomb4
methods: [qplex]
set: [checkpoint.keep_last=16]  # every 200k checkpoint kept: the 1M models are evaluated too
seeds: 0..1
t_max: 3000000
