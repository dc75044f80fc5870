task: surcomb4
method: ldsa
seed: 0
t_max: 1000000
batch_envs: 8
device: cpu
label: ''
preset: paper
agent:
  hidden_dim: 64
explore:
  epsilon_start: 1.0
  epsilon_finish: 0.05
  epsilon_anneal_steps: 50000
learner:
  gamma: 0.99
  lr: 0.0005
  optim_alpha: 0.99
  optim_eps: 1.0e-05
  grad_norm_clip: 10.0
  batch_size_episodes: 32
  target_update_interval_episodes: 200
  updates_per_episode: 1
  double_q: true
  gru_kernel: auto
  cpu_matmul: auto
  timeout_is_terminal: true
mixer:
  embed_dim: 32
  hypernet_embed: 64
  n_heads: 4
  n_kernels: 4
  attention_reg_coef: 0.0
buffer:
  capacity_episodes: 5000
  obs_dtype: float16
test:
  interval_steps: 10000
  episodes: 32
log:
  interval_steps: 2000
checkpoint:
  interval_steps: 200000
  keep_last: 3
  save_buffer: true
env:
  backend: sim
  sim_device: cpu
trama:
  mixer: qplex
  n_cl: null
  adaptive_n_cl: false
  n_cl_min: 2
  n_cl_max: 16
  n_codes: 256
  latent_dim: 4
  vqvae_hidden_dim: 64
  vqvae_lr: 0.0005
  vq_coef: 0.25
  commit_coef: 0.125
  coverage_coef: 0.125
  coverage_index: jtk
  jtk_range: inclusive
  unlabelled_coverage: random_class
  vqvae_loss_reduction: paper
  codebook_vq_grad: paper
  vqvae_update_interval_episodes: 10
  vqvae_every_update_until_t_env: null
  embedding: sum
  cluster_interval_episodes: 500
  cluster_interval_t_env: null
  cluster_start_t_env: 100000
  cluster_max_samples: 5000
  cluster_min_samples: 1000
  kmeans_n_init_first: 10
  centroid_carry_over: true
  cluster_min_distinct: 3
  silhouette_sample_size: 2000
  classifier_lr: 0.001
  classifier_epochs: null
  classifier_batch_size: 32
  classifier_inputs: standardised
  predictor_hidden_dim: 64
  predictor_loss_coef: 0.1
  predictor_loss_reduction: mean
  class_repr: mlp
  constant_class: false
  class_repr_dim: 32
  class_repr_frozen: false
emc:
  memory_capacity: 1000000
  key_dim: 4
  memory_coef: 0.1
  curiosity_coef: 0.001
  curiosity_decay_rate: 0.9
  curiosity_decay_every_steps: 100000
  curiosity_decay_floor: 0.0
  curiosity_target: ext
  soft_update_tau: 0.005
lagma:
  reward_config: auto
  n_codes: null
  latent_dim: 8
  vqvae_hidden_dim: 64
  vqvae_lr: 0.0005
  vq_coef: null
  commit_coef: null
  coverage_coef: null
  vqvae_update_interval_episodes: null
  warmup_t_env: 50000
  value_update_interval_episodes: null
  value_buffer_size: 100
  top_k_sequences: 30
  sequence_every_steps: 5
  vqvae_loss_reduction: code
  store_padding: false
  codebook_vq_grad: paper
maser:
  intrinsic_coef: 0.03
  subgoal_alpha: 0.5
  aux_scale: 0.001
  individual_coef: 1.0
  mix_coef: 1.0
  explore_coef: 1.0
  distance_coef: 1.0
  phi_hidden_dim: 128
  representation: trained
  explore_q: online
ldsa:
  n_subtasks: 4
  subtask_dim: 64
  diversity_coef: 0.001
  consistency_coef: 0.001
  consistency_pairs: real
rode:
  n_role_clusters: 5
  role_interval: 5
  action_latent_dim: 20
  state_latent_dim: 32
  initial_roles: 3
  role_update_t_env: 50000
  encoder_lr: 0.0005
  encoder_reward_coef: 10.0
  encoder_obs_loss: squared
  encoder_mask_padding: true
  kmeans_n_init: 10
  kmeans_seed: 0
  role_subsets: clusters
  learner_roles: stored
  learner_role_epsilon: 0.05
  restrict_exploration: true
  restrict_targets: true
  train_added_heads: true
  role_bootstrap: next_decision
  epsilon_anneal_steps: 70000
  epsilon_anneal_steps_after_roles: 70000
  role_epsilon_finish: 0.05
riskq:
  n_quantiles: 32
  risk_measure: wang
  risk_param: 0.75
  distortion_weight_max: 5.0
  td_lambda: 0.6
  huber_kappa: 1.0
  loss_fraction_axis: prediction
  mixer_keys: unit_features
  mixer_embed_dim: 16
  mixer_query_hidden: 32
  mixer_weight_hidden: 32
  mixer_offset_hidden: 16
updet:
  emb: 32
  heads: 3
  depth: 2
  ff_mult: 4
  mixer: qmix
  mask_absent_entities: false
