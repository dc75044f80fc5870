# TRAMA `released` on surcomb4 to 1M first (issue 25): the constant-class arm's partner at equal seeds, commit and
# budget; trama_released_seeds23.yaml later extends the same run folders to 3M.
tasks: surcomb4
methods: [trama]
preset: released
set: [checkpoint.keep_last=16]  # every 200k checkpoint kept: the 1M models are evaluated too
seeds: 2..3
t_max: 1000000
