# QPLEX (paper preset) on surcomb4 to 3M env steps (issue 25; trained afresh: the 1M checkpoints were not kept).
tasks: surcomb4
methods: [qplex]
seeds: 2..3
t_max: 3000000
