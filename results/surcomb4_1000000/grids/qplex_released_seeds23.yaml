# QPLEX under the released preset (its attention regulariser, 0.001): TRAMA `released` without the class input,
# at TRAMA `released`'s seeds 2-3 (the training-time class-input ablation).
tasks: surcomb4
methods: [qplex]
preset: released
seeds: 2..3
t_max: 1000000
