# TRAMA `released` with the constant-class ablation (every agent acts on f_g of class 0, in training and at
# test; pi_zeta, the VQ-VAE and the clustering still run), at TRAMA `released`'s seeds (issue 25).
tasks: surcomb4
methods: [trama]
preset: released
set: [trama.constant_class=true]
seeds: 2..3
t_max: 1000000
