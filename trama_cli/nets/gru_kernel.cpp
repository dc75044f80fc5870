// A one-layer GRU over a whole sequence, forward and backward, for the learner's CPU unrolls.
//
// Why: ATen's CPU GRU runs each step as a dozen small ops, and autograd records each of them, so at the
// learner's sizes (N = B*A = 160 rows, H = 64, T ~ 100) dispatch and autograd bookkeeping, not arithmetic,
// set the cost. Here a forward step is one matmul plus one fused elementwise pass, a backward step one fused
// pass plus one addmm; the weight gradient is a single matmul over all steps at the end. The hidden bias is
// added in the forward's elementwise pass (an addmm would first copy it into every row of each step's output).
//
// PyTorch's gate convention (r, z, n; the reset gate applied to the hidden projection, bias included):
//   r = sigmoid(gi_r + gh_r), z = sigmoid(gi_z + gh_z), n = tanh(gi_n + r * gh_n), h' = (1 - z) n + z h
// with gi = x W_ih^T precomputed by the caller for all steps (b_ih is added here: a matmul with a bias first
// copies the bias into every row of its [T*N, 3H] output, a pass over memory as long as the product's) and
// gh = h W_hh^T + b_hh.

#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/library.h>

#include <cmath>
#include <vector>

namespace {

inline float sigmoid(float v) { return 1.0f / (1.0f + std::exp(-v)); }

// One row of one step: gate pre-activations a (input part x W_ih^T, 3H, its bias e added here) and b (hidden
// part h W_hh^T, 3H, its bias c added here), state h -> out. Restrict-qualified and branch-free so that the
// compiler vectorises it, exp and tanh included (libmvec).
template <bool SAVE>
inline void forward_row(const float* __restrict__ a, const float* __restrict__ e, const float* __restrict__ b,
                        const float* __restrict__ c, const float* __restrict__ h, float* __restrict__ out,
                        float* __restrict__ s, int64_t H) {
  for (int64_t j = 0; j < H; ++j) {
    const float r = sigmoid(a[j] + e[j] + b[j] + c[j]);
    const float z = sigmoid(a[H + j] + e[H + j] + b[H + j] + c[H + j]);
    const float hn = b[2 * H + j] + c[2 * H + j];
    const float n = std::tanh(a[2 * H + j] + e[2 * H + j] + r * hn);
    out[j] = (1.0f - z) * n + z * h[j];
    if (SAVE) {
      s[j] = r;
      s[H + j] = z;
      s[2 * H + j] = n;
      s[3 * H + j] = hn;
    }
  }
}

// The same row backwards: saved (r, z, n, gh_n), the step's input state h, the gradient w.r.t. its output
// (dh from later steps + go from the loss) -> gate gradients (input part da; hidden part db, whose r and z
// thirds equal da's, and its n third again in db_n for the weight gradient) and the direct part of the
// gradient w.r.t. h.
inline void backward_row(const float* __restrict__ s, const float* __restrict__ h, const float* __restrict__ go,
                         const float* __restrict__ dh, float* __restrict__ da, float* __restrict__ db,
                         float* __restrict__ db_n, float* __restrict__ direct, int64_t H) {
  for (int64_t j = 0; j < H; ++j) {
    const float g = dh[j] + go[j];
    const float r = s[j], z = s[H + j], n = s[2 * H + j], hn = s[3 * H + j];
    const float dn = g * (1.0f - z) * (1.0f - n * n);
    const float dz = g * (h[j] - n) * z * (1.0f - z);
    const float dr = dn * hn * r * (1.0f - r);
    da[j] = dr;
    da[H + j] = dz;
    da[2 * H + j] = dn;
    db[j] = dr;
    db[H + j] = dz;
    db[2 * H + j] = dn * r;
    db_n[j] = dn * r;
    direct[j] = g * z;
  }
}

// Rows computed at each step: active [T] int64, non-increasing (the learner sorts episodes longest first, so
// the rows still inside their episode are a prefix), or empty for all N. A row past its count keeps its state
// (h' = h) and gets no gate gradients, so padded steps cost a copy instead of a matmul row and a gate pass.
std::vector<int64_t> step_rows(const at::Tensor& active, int64_t T, int64_t N) {
  std::vector<int64_t> rows(T, N);
  if (active.numel() == 0) return rows;
  TORCH_CHECK(active.numel() == T && active.scalar_type() == at::kLong, "gru: active must be int64 [T]");
  const at::Tensor a = active.contiguous();
  const int64_t* p = a.data_ptr<int64_t>();
  for (int64_t t = 0; t < T; ++t) {
    TORCH_CHECK(p[t] >= 0 && p[t] <= N && (t == 0 || p[t] <= p[t - 1]), "gru: active must be non-increasing in [0, N]");
    rows[t] = p[t];
  }
  return rows;
}

// x [n, K] @ w[N, K]^T by oneDNN, through torch's own op (nets/linear.py says why): w may be a transposed view.
// At these sizes (n <= B * A rows) oneDNN keeps one kernel per row count, so every step's shape is reused.
at::Tensor onednn_linear(const at::Tensor& x, const at::Tensor& w) {
  static const c10::OperatorHandle op =
      c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_linear_pointwise", "");
  std::vector<c10::IValue> stack{x, w, c10::IValue(), c10::IValue(std::string("none")),
                                 c10::IValue(c10::List<std::optional<c10::Scalar>>()), c10::IValue(std::string(""))};
  op.callBoxed(&stack);
  return stack[0].toTensor();
}

// Time-major throughout, so that each step's rows are contiguous (batch-first rows T steps apart cost a
// cache and TLB miss each). gi [T, N, 3H], h0 [N, H], w_hh [3H, H], b_ih, b_hh [3H] -> (hs [T + 1, N, H] with
// hs[0] = h0, saved [T, N, 4H] = (r, z, n, gh_n) per step for the active rows, empty unless `save`).
std::vector<at::Tensor> gru_forward(const at::Tensor& gi_in, const at::Tensor& h0, const at::Tensor& w_hh,
                                    const at::Tensor& b_ih, const at::Tensor& b_hh, bool save,
                                    const at::Tensor& active) {
  TORCH_CHECK(gi_in.dim() == 3 && h0.dim() == 2, "gru_forward: gi [T, N, 3H], h0 [N, H]");
  TORCH_CHECK(gi_in.scalar_type() == at::kFloat && h0.scalar_type() == at::kFloat, "gru_forward: float32 only");
  const at::Tensor gi = gi_in.contiguous();
  const int64_t T = gi.size(0), N = gi.size(1), H = h0.size(1);
  TORCH_CHECK(gi.size(2) == 3 * H && h0.size(0) == N && b_ih.numel() == 3 * H && b_hh.numel() == 3 * H,
              "gru_forward: shape mismatch");
  at::Tensor hs = at::empty({T + 1, N, H}, gi.options());
  hs[0].copy_(h0);
  at::Tensor saved = save ? at::empty({T, N, 4 * H}, gi.options()) : at::empty({0}, gi.options());
  at::Tensor gh = at::empty({N, 3 * H}, gi.options());
  const at::Tensor w_t = w_hh.t();
  const at::Tensor bias_i = b_ih.contiguous(), bias_h = b_hh.contiguous();
  const float* e_p = bias_i.data_ptr<float>();
  const float* c_p = bias_h.data_ptr<float>();
  float* hs_p = hs.data_ptr<float>();
  const float* gi_p = gi.data_ptr<float>();
  float* sv_p = save ? saved.data_ptr<float>() : nullptr;
  const std::vector<int64_t> rows = step_rows(active, T, N);
  for (int64_t t = 0; t < T; ++t) {
    const int64_t n = rows[t];
    if (n < N) hs[t + 1].narrow(0, n, N - n).copy_(hs[t].narrow(0, n, N - n));
    if (n == 0) continue;
    at::Tensor gh_n = gh.narrow(0, 0, n);
    at::mm_out(gh_n, hs[t].narrow(0, 0, n), w_t);
    const float* gh_p = gh.data_ptr<float>();
    at::parallel_for(0, n, 16, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const float* h = hs_p + (t * N + i) * H;
        float* out = hs_p + ((t + 1) * N + i) * H;
        const float* a = gi_p + (t * N + i) * 3 * H;
        if (sv_p) {
          forward_row<true>(a, e_p, gh_p + i * 3 * H, c_p, h, out, sv_p + (t * N + i) * 4 * H, H);
        } else {
          forward_row<false>(a, e_p, gh_p + i * 3 * H, c_p, h, out, nullptr, H);
        }
      }
    });
  }
  return {hs, saved};
}

// Gradients of the forward above (the same `active`). d_hs [T + 1, N, H]: loss gradient w.r.t. hs. Returns
// (d_gi [T, N, 3H], d_h0 [N, H], d_w_hh [3H, H], d_b_ih [3H], d_b_hh [3H]).
std::vector<at::Tensor> gru_backward(const at::Tensor& d_hs_in, const at::Tensor& hs, const at::Tensor& saved,
                                     const at::Tensor& w_hh, const at::Tensor& active) {
  const at::Tensor d_hs = d_hs_in.contiguous();
  const int64_t T = d_hs.size(0) - 1, N = d_hs.size(1), H = d_hs.size(2);
  at::Tensor d_gi = at::empty({T, N, 3 * H}, d_hs.options());
  // Only the n third of the hidden-side gate gradients is kept for all steps (its r and z thirds are d_gi's);
  // the whole of one step's, which the recurrence needs, lives in a scratch that stays in cache.
  at::Tensor d_gh_n = at::empty({T, N, H}, d_hs.options());
  at::Tensor d_gh_t = at::empty({N, 3 * H}, d_hs.options());
  // dh: gradient w.r.t. hs[t + 1] arriving from later steps (none after the last).
  at::Tensor dh = at::zeros({N, H}, d_hs.options());
  at::Tensor direct = at::empty({N, H}, d_hs.options());
  const float* g_out = d_hs.data_ptr<float>();
  const float* sv = saved.data_ptr<float>();
  const float* hs_p = hs.data_ptr<float>();
  float* dgi_p = d_gi.data_ptr<float>();
  float* dghn_p = d_gh_n.data_ptr<float>();
  float* dght_p = d_gh_t.data_ptr<float>();
  const std::vector<int64_t> rows = step_rows(active, T, N);
  for (int64_t t = T - 1; t >= 0; --t) {
    const int64_t n = rows[t];
    const float* dh_p = dh.data_ptr<float>();
    float* direct_p = direct.data_ptr<float>();
    if (n < N) {  // rows past their episode carried their state, so their gradient passes straight through
      d_gi[t].narrow(0, n, N - n).zero_();
      d_gh_n[t].narrow(0, n, N - n).zero_();
      dh.narrow(0, n, N - n).add_(d_hs[t + 1].narrow(0, n, N - n));
    }
    if (n == 0) continue;
    at::parallel_for(0, n, 16, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        backward_row(sv + (t * N + i) * 4 * H, hs_p + (t * N + i) * H, g_out + ((t + 1) * N + i) * H, dh_p + i * H,
                     dgi_p + (t * N + i) * 3 * H, dght_p + i * 3 * H, dghn_p + (t * N + i) * H, direct_p + i * H, H);
      }
    });
    // Gradient w.r.t. hs[t]: the direct path plus the path through the hidden projection.
    at::Tensor dh_n = dh.narrow(0, 0, n);
    at::addmm_out(dh_n, direct.narrow(0, 0, n), d_gh_t.narrow(0, 0, n), w_hh);
  }
  dh.add_(d_hs[0]);
  const at::Tensor h_flat = hs.narrow(0, 0, T).view({T * N, H});
  const at::Tensor rz = d_gi.view({T * N, 3 * H}).narrow(1, 0, 2 * H);  // strided rows: BLAS reads them in place
  const at::Tensor n_part = d_gh_n.view({T * N, H});
  at::Tensor d_w_hh = at::cat({at::mm(rz.t(), h_flat), at::mm(n_part.t(), h_flat)}, 0);
  const at::Tensor rz_sum = rz.sum(0);  // the r and z thirds of both biases' gradients are the same
  at::Tensor d_b_ih = at::cat({rz_sum, d_gi.view({T * N, 3 * H}).narrow(1, 2 * H, H).sum(0)}, 0);
  at::Tensor d_b_hh = at::cat({rz_sum, n_part.sum(0)}, 0);
  return {d_gi, dh, d_w_hh, d_b_ih, d_b_hh};
}


// Step offsets of a packed layout: step t's rows are packed rows [off[t], off[t] + rows[t]); returns P.
int64_t packed_offsets(const std::vector<int64_t>& rows, std::vector<int64_t>& off) {
  off.assign(rows.size(), 0);
  int64_t p = 0;
  for (size_t t = 0; t < rows.size(); ++t) {
    off[t] = p;
    p += rows[t];
  }
  return p;
}

// The forward above on a packed layout: only the rows each step computes are stored, step after step
// (active [T] non-increasing, as above). gi [P, 3H] -> (hs [P, H]: each computed row's new state, saved
// [P, 4H]). A row's state at step t > 0 is its output of step t - 1, which exists since the counts never grow;
// so neither padded inputs nor padded outputs are ever built, read or copied. onednn_min_rows > 0: a step of at
// least that many rows has its hidden product on oneDNN (fewer: MKL's, cheaper per call); 0: always MKL's.
std::vector<at::Tensor> gru_forward_packed(const at::Tensor& gi_in, const at::Tensor& h0_in, const at::Tensor& w_hh,
                                           const at::Tensor& b_ih, const at::Tensor& b_hh, bool save,
                                           const at::Tensor& active, int64_t onednn_min_rows) {
  TORCH_CHECK(gi_in.dim() == 2 && h0_in.dim() == 2, "gru_forward_packed: gi [P, 3H], h0 [N, H]");
  TORCH_CHECK(gi_in.scalar_type() == at::kFloat && h0_in.scalar_type() == at::kFloat, "gru_forward_packed: float32 only");
  const at::Tensor gi = gi_in.contiguous(), h0 = h0_in.contiguous();
  const int64_t N = h0.size(0), H = h0.size(1), T = active.numel();
  const std::vector<int64_t> rows = step_rows(active, T, N);
  std::vector<int64_t> off;
  const int64_t P = packed_offsets(rows, off);
  TORCH_CHECK(gi.size(0) == P && gi.size(1) == 3 * H && b_ih.numel() == 3 * H && b_hh.numel() == 3 * H,
              "gru_forward_packed: shape mismatch");
  at::Tensor hs = at::empty({P, H}, gi.options());
  at::Tensor saved = save ? at::empty({P, 4 * H}, gi.options()) : at::empty({0}, gi.options());
  at::Tensor gh = at::empty({N, 3 * H}, gi.options());
  const at::Tensor w_t = w_hh.t();
  const at::Tensor bias_i = b_ih.contiguous(), bias_h = b_hh.contiguous();
  const float* e_p = bias_i.data_ptr<float>();
  const float* c_p = bias_h.data_ptr<float>();
  float* hs_p = hs.data_ptr<float>();
  const float* gi_p = gi.data_ptr<float>();
  float* sv_p = save ? saved.data_ptr<float>() : nullptr;
  for (int64_t t = 0; t < T; ++t) {
    const int64_t n = rows[t];
    if (n == 0) break;  // counts never grow again
    const at::Tensor prev = t == 0 ? h0.narrow(0, 0, n) : hs.narrow(0, off[t - 1], n);
    at::Tensor gh_n = gh.narrow(0, 0, n);
    if (onednn_min_rows > 0 && n >= onednn_min_rows) {
      gh_n = onednn_linear(prev, w_hh);
    } else {
      at::mm_out(gh_n, prev, w_t);
    }
    const float* gh_p = gh_n.data_ptr<float>();
    const float* prev_p = prev.data_ptr<float>();
    const int64_t o = off[t];
    at::parallel_for(0, n, 16, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        const float* a = gi_p + (o + i) * 3 * H;
        if (sv_p) {
          forward_row<true>(a, e_p, gh_p + i * 3 * H, c_p, prev_p + i * H, hs_p + (o + i) * H, sv_p + (o + i) * 4 * H, H);
        } else {
          forward_row<false>(a, e_p, gh_p + i * 3 * H, c_p, prev_p + i * H, hs_p + (o + i) * H, nullptr, H);
        }
      }
    });
  }
  return {hs, saved};
}

// Gradients of the packed forward. d_hs [P, H]: loss gradient w.r.t. each packed output. Returns (d_gi [P, 3H],
// d_h0 [N, H], d_w_hh [3H, H], d_b_ih [3H], d_b_hh [3H]). onednn_rows > 0: the products on oneDNN (a step's only
// from onednn_min_rows rows, as in the forward), and all steps' hidden-side gate gradients kept in one [rows, 3H]
// block (rows = P padded as nets/linear.py's padded_rows, the tail zero) so that the weight gradient is one
// product of a shape oneDNN has seen before; 0: MKL's, as below.
std::vector<at::Tensor> gru_backward_packed(const at::Tensor& d_hs_in, const at::Tensor& hs, const at::Tensor& h0_in,
                                            const at::Tensor& saved, const at::Tensor& w_hh, const at::Tensor& active,
                                            int64_t onednn_rows, int64_t onednn_min_rows) {
  const at::Tensor d_hs = d_hs_in.contiguous(), h0 = h0_in.contiguous();
  const int64_t N = h0.size(0), H = h0.size(1), T = active.numel();
  const std::vector<int64_t> rows = step_rows(active, T, N);
  std::vector<int64_t> off;
  const int64_t P = packed_offsets(rows, off);
  TORCH_CHECK(d_hs.size(0) == P && hs.size(0) == P && saved.size(0) == P, "gru_backward_packed: shape mismatch");
  const bool onednn = onednn_rows > 0;
  TORCH_CHECK(!onednn || onednn_rows >= P, "gru_backward_packed: onednn_rows below the packed row count");
  const int64_t R = onednn ? onednn_rows : P;  // rows of the weight-gradient operands
  const auto opts = d_hs.options();
  at::Tensor d_gi = at::empty({P, 3 * H}, opts);
  // MKL: the n third of the hidden-side gate gradients for all steps (r and z thirds are d_gi's), the whole of
  // one step's in a scratch that stays in cache. oneDNN: all three thirds for all steps (d_gh_all).
  at::Tensor d_gh_n = onednn ? at::empty({N, H}, opts) : at::empty({P, H}, opts);
  at::Tensor d_gh_t = at::empty({N, 3 * H}, opts);
  at::Tensor d_gh_all = onednn ? at::empty({R, 3 * H}, opts) : at::Tensor();
  // dh: gradient w.r.t. a row's state from later steps. A row that a later step does not compute has none, and
  // since counts only shrink over time, no later step ever wrote to it: zero from the start is all it needs.
  at::Tensor dh = at::zeros({N, H}, opts);
  at::Tensor direct = at::empty({N, H}, opts);
  // Each packed row's input state, for the weight gradient (one matmul over all P rows at the end).
  at::Tensor h_prev = at::empty({R, H}, opts);
  if (R > P) {
    h_prev.narrow(0, P, R - P).zero_();
    d_gh_all.narrow(0, P, R - P).zero_();
  }
  const float* g_out = d_hs.data_ptr<float>();
  const float* sv = saved.data_ptr<float>();
  float* dgi_p = d_gi.data_ptr<float>();
  float* dghn_p = d_gh_n.data_ptr<float>();
  for (int64_t t = T - 1; t >= 0; --t) {
    const int64_t n = rows[t];
    if (n == 0) continue;
    const int64_t o = off[t];
    at::Tensor prev_rows = h_prev.narrow(0, o, n);
    prev_rows.copy_(t == 0 ? h0.narrow(0, 0, n) : hs.narrow(0, off[t - 1], n));
    const float* prev_p = prev_rows.data_ptr<float>();
    const float* dh_p = dh.data_ptr<float>();
    float* direct_p = direct.data_ptr<float>();
    at::Tensor d_gh_step = onednn ? d_gh_all.narrow(0, o, n) : d_gh_t.narrow(0, 0, n);
    float* dgh_p = d_gh_step.data_ptr<float>();
    float* dgn_p = onednn ? dghn_p : dghn_p + o * H;  // oneDNN: a scratch (d_gh_all holds the n third too)
    at::parallel_for(0, n, 16, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        backward_row(sv + (o + i) * 4 * H, prev_p + i * H, g_out + (o + i) * H, dh_p + i * H, dgi_p + (o + i) * 3 * H,
                     dgh_p + i * 3 * H, dgn_p + i * H, direct_p + i * H, H);
      }
    });
    at::Tensor dh_n = dh.narrow(0, 0, n);
    if (onednn && n >= onednn_min_rows) {
      at::add_out(dh_n, direct.narrow(0, 0, n), onednn_linear(d_gh_step, w_hh.t()));
    } else {
      at::addmm_out(dh_n, direct.narrow(0, 0, n), d_gh_step, w_hh);
    }
  }
  if (onednn) {
    // d_w_hh = d_gh_all^T h_prev, as (h_prev^T d_gh_all)^T: oneDNN copies its first operand row-major, and
    // h_prev is the narrower one. The r and z thirds of d_gh_all's column sums are d_gi's.
    at::Tensor d_w_hh = onednn_linear(h_prev.t(), d_gh_all.t()).t().contiguous();
    at::Tensor d_b_hh = d_gh_all.sum(0);
    at::Tensor d_b_ih = at::cat({d_b_hh.narrow(0, 0, 2 * H), d_gi.narrow(1, 2 * H, H).sum(0)}, 0);
    return {d_gi, dh, d_w_hh, d_b_ih, d_b_hh};
  }
  const at::Tensor rz = d_gi.narrow(1, 0, 2 * H);  // strided rows: BLAS reads them in place
  at::Tensor d_w_hh = at::cat({at::mm(rz.t(), h_prev), at::mm(d_gh_n.t(), h_prev)}, 0);
  const at::Tensor rz_sum = rz.sum(0);
  at::Tensor d_b_ih = at::cat({rz_sum, d_gi.narrow(1, 2 * H, H).sum(0)}, 0);
  at::Tensor d_b_hh = at::cat({rz_sum, d_gh_n.sum(0)}, 0);
  return {d_gi, dh, d_w_hh, d_b_ih, d_b_hh};
}

}  // namespace

TORCH_LIBRARY(trama_gru, m) {
  m.def("forward(Tensor gi, Tensor h0, Tensor w_hh, Tensor b_ih, Tensor b_hh, bool save, Tensor active) -> Tensor[]");
  m.def("backward(Tensor d_hs, Tensor hs, Tensor saved, Tensor w_hh, Tensor active) -> Tensor[]");
  m.def("forward_packed(Tensor gi, Tensor h0, Tensor w_hh, Tensor b_ih, Tensor b_hh, bool save, Tensor active, int onednn_min_rows) -> Tensor[]");
  m.def("backward_packed(Tensor d_hs, Tensor hs, Tensor h0, Tensor saved, Tensor w_hh, Tensor active, int onednn_rows, int onednn_min_rows) -> Tensor[]");
}

TORCH_LIBRARY_IMPL(trama_gru, CPU, m) {
  m.impl("forward", &gru_forward);
  m.impl("backward", &gru_backward);
  m.impl("forward_packed", &gru_forward_packed);
  m.impl("backward_packed", &gru_backward_packed);
}
