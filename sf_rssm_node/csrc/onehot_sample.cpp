// One-hot draws from categoricals by inverting their CDF in one pass over the probabilities: what
// `one_hot(clamp_max(sum(cumsum(p) < u), C - 1), C)` computes in six libtorch ops, with the cumulative sums in
// double as libtorch's cumsum takes them, so that the draws are the same. For float tensors on the CPU; others take
// those ops.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <algorithm>
#include <cstdint>

#include "ffi.h"

namespace {

at::Tensor onehot_sample(const at::Tensor& probs, const at::Tensor& uniform) {
  const int64_t classes = probs.size(-1), rows = probs.numel() / classes;
  TORCH_CHECK(uniform.numel() == rows, "onehot_sample: ", rows, " categoricals but ", uniform.numel(), " uniforms");
  if (!sf_rssm::cpu_float(probs) || !sf_rssm::cpu_float(uniform)) {
    const auto below = probs.reshape({rows, classes}).cumsum(-1).lt(uniform.reshape({rows, 1}));
    const auto onehot = at::one_hot(below.sum(-1).clamp_max(classes - 1), classes).to(at::kFloat);
    return onehot.reshape(probs.sizes());
  }
  const auto p = probs.contiguous(), u = uniform.contiguous();
  auto out = at::zeros_like(p, at::MemoryFormat::Contiguous);
  const float *pp = p.data_ptr<float>(), *up = u.data_ptr<float>();
  float* op = out.data_ptr<float>();
  at::parallel_for(0, rows, 2048, [&](int64_t begin, int64_t end) {
    for (int64_t r = begin; r < end; ++r) {
      double cumulative = 0.0;
      int64_t below = 0;
      for (int64_t j = 0; j < classes; ++j) {
        cumulative += pp[r * classes + j];
        below += static_cast<float>(cumulative) < up[r];
      }
      op[r * classes + std::min(below, classes - 1)] = 1.0f;
    }
  });
  return out;
}

}  // namespace

extern "C" {

// probs [..., C] and one uniform per categorical ([...] of them) -> one-hot float [..., C], or null with the
// error's text in *error.
at::Tensor* sf_rssm_onehot_sample(const at::Tensor* probs, const at::Tensor* uniform, const char** error) {
  return sf_rssm::new_tensor_or_error(error, [&] { return onehot_sample(*probs, *uniform); });
}

}  // extern "C"
