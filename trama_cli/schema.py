"""The documented schemas of what a run folder holds; writers and readers both import these names.

metrics.csv is one tidy (long) table, a row per logged value:

    t_env      int    environment steps taken so far (summed over the batch of envs)
    episode    int    episodes collected so far
    wall_s     float  seconds since the run first started (resumes continue the clock)
    key        str    namespaced metric name, e.g. "test/return_mean" (see below)
    value      float

Keys are namespaced: `train/...` (collection and learner), `test/...` (greedy test runs),
`vqvae/...`, `cluster/...`, `predictor/...` (TRAMA modules), `emc/...`, `lagma/...` (the memory-based
baselines; LAGMA's VQ-VAE also logs `vqvae/...`), one namespace per other baseline named after it (`maser/...`,
`ldsa/...`, ...), `charts/...` (throughput).
A per-task variant of a test key appends `/<task_label>`, e.g.
"test/battle_won_mean/3s2z|surrounded". Rows are appended only; a resumed run continues
after the last row of the checkpoint it resumed from, so no row is lost or written twice.

eval/*.csv (from `trama evaluate` and `trama ood-eval`) has one row per episode with
EVAL_COLUMNS; TRAMA runs add TRAMA_EVAL_COLUMNS (NaN for other methods).

clusters/<name>/ (from `trama cluster`, read by `trama plot embedding`), d = the VQ-VAE latent size:
    assignments.csv  CLUSTER_ASSIGNMENT_COLUMNS, one row per greedy episode
    centroids.csv    class, c0..c{d-1}: the K-means centroids of the trajectory embeddings
    latents.csv      CLUSTER_LATENT_COLUMNS + x0..x{d-1}: the encoder output x of every valid state
                     (t = 0..length) of every episode
    codebook.csv     code, x0..x{d-1}: the VQ codebook vectors, in the same space as the latents
    summary.json     CLUSTER_SUMMARY_KEYS
    embedding.png    the paper's Figure-4 view of latents.csv and codebook.csv (analysis/embedding.py)
"""

from __future__ import annotations

STAGING_PREFIX = ".creating-"
"""Name prefix of a run folder while `trama train` creates it; renamed into place once whole."""

METRICS_COLUMNS = ["t_env", "episode", "wall_s", "key", "value"]

# Test-run keys (greedy, 32 episodes every 10k env steps by default).
TEST_RETURN_MEAN = "test/return_mean"
TEST_RETURN_STD = "test/return_std"
TEST_WON_MEAN = "test/battle_won_mean"
TEST_EP_LENGTH_MEAN = "test/ep_length_mean"
# TRAMA predictor accuracy on test episodes at episode timestep t: f"test/pred_acc_t{t}"
PRED_ACC_TIMESTEPS = (0, 10, 20, 30)


def pred_acc_key(t_episode: int) -> str:
    return f"test/pred_acc_t{t_episode}"


def per_task_key(key: str, task_label: str) -> str:
    return f"{key}/{task_label}"


# Training-side keys.
TRAIN_RETURN_MEAN = "train/return_mean"
TRAIN_WON_MEAN = "train/battle_won_mean"
TRAIN_EPSILON = "train/epsilon"
TRAIN_TD_LOSS = "train/td_loss"
TRAIN_GRAD_NORM = "train/grad_norm"
CHARTS_SPS = "charts/env_steps_per_s"

# TRAMA keys.
VQ_RECON = "vqvae/recon_loss"
VQ_VQ = "vqvae/vq_loss"
VQ_COMMIT = "vqvae/commit_loss"
VQ_COVERAGE = "vqvae/coverage_loss"
VQ_CODES_IN_USE = "vqvae/codes_in_use"
CLUSTER_SILHOUETTE = "cluster/silhouette"
CLUSTER_PRESERVED = "cluster/preserved_ratio"
CLUSTER_CLASSIFIER_LOSS = "cluster/classifier_loss"
CLUSTER_ARI = "cluster/ari"
CLUSTER_NMI = "cluster/nmi"
CLUSTER_N_CL = "cluster/n_cl"
CLUSTER_CODES_IN_USE = "cluster/codes_in_use"  # distinct codes in the M clustered sequences
CLUSTER_ACCEPTED = "cluster/accepted"  # 1 = labels written; 0 = too few distinct labels, discarded
PREDICTOR_LOSS = "predictor/loss"
# Over the agent-steps of the training rollouts (classes are sampled from pi_zeta's softmax there, the argmax at test):
TRAIN_CLASS_SAMPLE_IS_ARGMAX = "train/class_sample_is_argmax"  # share where the sampled class is the argmax
TRAIN_CLASS_TOP_PROB = "train/class_top_prob"  # pi_zeta's mean top probability

# EMC keys (means over the updates since the last train/... row).
EMC_MEMORY_SIZE = "emc/memory_size"  # entries in the episodic memory
EMC_MEMORY_HIT = "emc/memory_hit_ratio"  # share of real transitions whose next state has a memory entry
EMC_MEMORY_LOSS = "emc/memory_loss"  # the episodic term, weighted
EMC_INTRINSIC = "emc/intrinsic_reward_mean"  # beta x mean prediction error over real transitions
EMC_CURIOSITY_COEF = "emc/curiosity_coef"  # beta after its decay
EMC_PREDICTOR_LOSS = "emc/predictor_loss"
EMC_EXT_TD_LOSS = "emc/extrinsic_td_loss"  # TD loss of the extrinsic VDN whose Q_i the predictor learns

# LAGMA keys.
LAGMA_GOAL_HIT = "lagma/goal_hit_ratio"  # share of real transitions that reach a reference sequence's code
LAGMA_INTRINSIC = "lagma/intrinsic_reward_mean"  # mean latent-goal incentive over real transitions
LAGMA_SEQUENCES = "lagma/sequences_stored"  # goal-reaching sequences in memory (all codes)

# MASER keys.
MASER_INTRINSIC = "maser/intrinsic_reward_mean"  # mean over real transitions of the agents' mean r_int (before lambda)
MASER_SUBGOAL_STEP = "maser/subgoal_step_mean"  # mean subgoal step k_i over the batch's episodes and agents
MASER_INDIVIDUAL_LOSS = "maser/individual_td_loss"  # L_ind, unweighted
MASER_DISTANCE_LOSS = "maser/distance_loss"  # L_dist (the representation loss), unweighted
MASER_EXPLORE_LOSS = "maser/explore_loss"  # L_expl (the episodic-correction KL), unweighted
# LDSA keys (from the learner's online unroll of each update).
LDSA_DIVERSITY = "ldsa/diversity"  # mean squared distance between subtask vectors (before its weight)
LDSA_CONSISTENCY = "ldsa/consistency"  # mean KL between consecutive subtask distributions (before its weight)
LDSA_SWITCH_RATE = "ldsa/switch_rate"  # share of real consecutive agent-steps whose sampled subtask changed
# RODE keys (means over the updates since the last train/... row).
RODE_ROLE_TD_LOSS = "rode/role_td_loss"  # the role selector's TD loss over c-step segments
RODE_ROLE_TARGET_MEAN = "rode/role_target_mean"  # mean role-level TD target over real segments
RODE_ENCODER_LOSS = "rode/encoder_loss"  # the forward model's loss (its last step once the roles are formed)
RODE_ENCODER_OBS_LOSS = "rode/encoder_obs_loss"  # its next-observation term
RODE_N_ROLES = "rode/n_roles"  # roles in the role space (rode.initial_roles until it is formed)
RODE_EPSILON = "rode/epsilon"  # RODE's action epsilon (its own schedule; train/epsilon is the loop's)
RODE_ROLE_EPSILON = "rode/role_epsilon"  # the role selector's epsilon
# RiskQ keys (means over real transitions of the sampled batch).
RISKQ_JOINT_RISK = "riskq/joint_risk_mean"  # the risk value of the online joint distribution Z_jt
RISKQ_JOINT_MEAN = "riskq/joint_mean"  # the mean of Z_jt's atoms
RISKQ_QUANTILE_SPREAD = "riskq/quantile_spread"  # Z_jt's highest atom minus its lowest (0: a collapsed distribution)

EVAL_COLUMNS = [
    "task",  # task name the episode ran on, e.g. "ood1"
    "task_id",  # int from env.task_ids()
    "task_label",  # e.g. "1c4s|surrounded"
    "seed",  # evaluation seed
    "episode",  # index within this evaluation
    "return",  # undiscounted, SMACv2-scaled
    "won",  # 0/1
    "length",  # steps
    "dead_allies",
    "dead_enemies",
]
TRAMA_EVAL_COLUMNS = [
    "pred_confidence",  # share of (agent, step) predictions on the episode's majority predicted class
    "pred_majority_class",  # that majority class
    "classifier_class",  # f_psi's class of the whole episode (the run's last clustering); -1 before one
]

# run.json keys written at start and updated at the end of each session of a run.
# environment_lock: {file, sha256, mismatches} of constraints.txt (trama_cli/lock.py).
RUN_JSON_KEYS = ["command", "git_commit", "versions", "environment_lock", "host", "started_at", "updated_at", "wall_s", "t_env"]
# run.json keys each training session writes about what ran it (learn/loop.py, trama_cli/threads.py): the GRU
# kernel used, the library of the CPU matmuls (nets/linear.py), torch's intra-op and inter-op thread counts, and
# the OpenMP/MKL environment variables (null: unset).
RUN_JSON_SESSION_KEYS = ["gru_kernel", "cpu_matmul", "torch_threads", "torch_interop_threads", "openmp_env"]

# `trama cluster` output folder (see the module docstring).
CLUSTER_ASSIGNMENTS = "assignments.csv"
CLUSTER_CENTROIDS = "centroids.csv"
CLUSTER_LATENTS = "latents.csv"
CLUSTER_CODEBOOK = "codebook.csv"
CLUSTER_SUMMARY = "summary.json"
CLUSTER_FIGURE = "embedding.png"
CLUSTER_ASSIGNMENT_COLUMNS = [
    "episode",  # index within this clustering
    "task_id", "task_label",  # ground truth, for ARI/NMI only
    "label",  # K-means class of the episode's trajectory embedding
    "classifier_label",  # f_psi's class for it
    "pred_majority_class", "pred_confidence",  # the agents' majority predicted class and its share
    "length", "return", "won",
]
CLUSTER_LATENT_COLUMNS = ["episode", "t"]  # then x0..x{d-1}
CLUSTER_SUMMARY_KEYS = [
    "silhouette", "ari", "nmi",  # ARI/NMI against the true task ids; null where undefined
    "n_cl", "init",  # "trained_centroids" or "kmeans++"
    "episodes", "seed", "checkpoint", "task", "backend", "embedding",
    "prediction_agreement",  # share of episodes whose agents' majority class is the K-means class
    "classifier_agreement",  # share whose f_psi class is the K-means class
]


def latent_columns(d: int) -> list[str]:
    """x0..x{d-1}: the coordinates of latents.csv and codebook.csv."""
    return [f"x{i}" for i in range(d)]
