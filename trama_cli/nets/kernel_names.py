"""The names of the learner's kernel choices, kept apart from the modules that load torch so that the config
can validate them without it: how nets/gru_sequence.py unrolls a GRU (learner.gru_kernel) and which library
runs nets/linear.py's CPU matrix products (learner.cpu_matmul)."""

GRU_KERNELS = ("auto", "cpp", "aten")
CPU_MATMULS = ("auto", "onednn", "aten")
