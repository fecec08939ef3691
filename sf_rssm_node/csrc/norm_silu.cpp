// silu(LayerNorm(x)) over the last axis as one libtorch autograd op: one pass over x forward and one backward,
// where LayerNorm then SiLU take two each and keep both inputs. For float tensors on the CPU; anything else
// goes through libtorch's own layer_norm and silu.
#include <ATen/ATen.h>
#include <ATen/Parallel.h>
#include <torch/csrc/autograd/custom_function.h>

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "ffi.h"

#if defined(__x86_64__)
namespace sf_rssm_avx2 {
void norm_silu_forward(const float* x, const float* w, const float* b, float* y, float* mean, float* rstd,
                       int64_t begin, int64_t end, int64_t width, float eps);
void norm_silu_backward(const float* g, const float* x, const float* w, const float* b, const float* mean,
                        const float* rstd, float* dx, float* dw, float* db, int64_t begin, int64_t end, int64_t width);
}  // namespace sf_rssm_avx2
#define SF_RSSM_AVX2 1
#endif

namespace {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

float sigmoid(float z) { return 1.0f / (1.0f + std::exp(-z)); }

void forward_rows(const float* x, const float* w, const float* b, float* y, float* mean, float* rstd, int64_t begin,
                  int64_t end, int64_t width, float eps) {
  for (int64_t r = begin; r < end; ++r) {
    const float* xr = x + r * width;
    float* yr = y + r * width;
    float sum = 0.0f;
    for (int64_t j = 0; j < width; ++j) sum += xr[j];
    const float m = sum / static_cast<float>(width);
    float squares = 0.0f;
    for (int64_t j = 0; j < width; ++j) squares += (xr[j] - m) * (xr[j] - m);
    const float rs = 1.0f / std::sqrt(squares / static_cast<float>(width) + eps);
    for (int64_t j = 0; j < width; ++j) {
      const float z = (xr[j] - m) * rs * w[j] + b[j];
      yr[j] = z * sigmoid(z);
    }
    mean[r] = m;
    rstd[r] = rs;
  }
}

void backward_rows(const float* g, const float* x, const float* w, const float* b, const float* mean,
                   const float* rstd, float* dx, float* dw, float* db, int64_t begin, int64_t end, int64_t width) {
  for (int64_t r = begin; r < end; ++r) {
    const float *xr = x + r * width, *gr = g + r * width;
    float* dxr = dx + r * width;
    float sum_dxhat = 0.0f, sum_dxhat_xhat = 0.0f;
    for (int64_t j = 0; j < width; ++j) {
      const float xhat = (xr[j] - mean[r]) * rstd[r];
      const float z = xhat * w[j] + b[j], s = sigmoid(z);
      const float dz = gr[j] * s * (1.0f + z * (1.0f - s));
      dw[j] += dz * xhat;
      db[j] += dz;
      dxr[j] = dz * w[j];
      sum_dxhat += dxr[j];
      sum_dxhat_xhat += dxr[j] * xhat;
    }
    const float a = sum_dxhat / static_cast<float>(width), c = sum_dxhat_xhat / static_cast<float>(width);
    for (int64_t j = 0; j < width; ++j) {
      const float xhat = (xr[j] - mean[r]) * rstd[r];
      dxr[j] = rstd[r] * (dxr[j] - a - xhat * c);
    }
  }
}

using ForwardRows = decltype(&forward_rows);
using BackwardRows = decltype(&backward_rows);

#ifdef SF_RSSM_AVX2
bool avx2_rows(int64_t width) {
  static const bool cpu = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return cpu && width % 8 == 0;
}
ForwardRows forward_kernel(int64_t width) { return avx2_rows(width) ? sf_rssm_avx2::norm_silu_forward : forward_rows; }
BackwardRows backward_kernel(int64_t width) {
  return avx2_rows(width) ? sf_rssm_avx2::norm_silu_backward : backward_rows;
}
#else
ForwardRows forward_kernel(int64_t) { return forward_rows; }
BackwardRows backward_kernel(int64_t) { return backward_rows; }
#endif

// Rows split into at most one block per thread, each at least ~16k values (smaller inputs run on the calling
// thread: the time loops' rows are a few hundred values). A fixed split makes the weight gradients' summation
// order, and so the result, independent of thread timing.
struct Blocks {
  int64_t count, rows;
  Blocks(int64_t total_rows, int64_t width) {
    const int64_t grain = std::max<int64_t>(1, 16384 / width);
    count = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), (total_rows + grain - 1) / grain));
    rows = (total_rows + count - 1) / count;
  }
  template <typename F>
  void run(int64_t total_rows, const F& f) const {
    at::parallel_for(0, count, 1, [&](int64_t first, int64_t last) {
      for (int64_t k = first; k < last; ++k) f(k, k * rows, std::min(total_rows, (k + 1) * rows));
    });
  }
};

class NormSilu : public torch::autograd::Function<NormSilu> {
 public:
  static at::Tensor forward(AutogradContext* ctx, at::Tensor x, at::Tensor w, at::Tensor b, double eps) {
    const int64_t width = x.size(-1), total = x.numel() / width;
    x = x.contiguous();
    w = w.contiguous();
    b = b.contiguous();
    auto y = at::empty_like(x, at::MemoryFormat::Contiguous);
    auto mean = at::empty({total}, x.options()), rstd = at::empty({total}, x.options());
    const float *xp = x.data_ptr<float>(), *wp = w.data_ptr<float>(), *bp = b.data_ptr<float>();
    float *yp = y.data_ptr<float>(), *mp = mean.data_ptr<float>(), *rp = rstd.data_ptr<float>();
    const auto rows = forward_kernel(width);
    Blocks(total, width).run(total, [&](int64_t, int64_t begin, int64_t end) {
      rows(xp, wp, bp, yp, mp, rp, begin, end, width, static_cast<float>(eps));
    });
    ctx->save_for_backward({x, w, b, mean, rstd});
    return y;
  }

  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    const auto saved = ctx->get_saved_variables();
    const auto &x = saved[0], &w = saved[1], &b = saved[2], &mean = saved[3], &rstd = saved[4];
    const auto g = grads[0].contiguous();
    const int64_t width = x.size(-1), total = x.numel() / width;
    const Blocks blocks(total, width);
    auto dx = at::empty_like(x, at::MemoryFormat::Contiguous);
    auto partial = at::zeros({blocks.count, 2, width}, x.options());  // each block's dw and db
    const float *gp = g.data_ptr<float>(), *xp = x.data_ptr<float>(), *wp = w.data_ptr<float>();
    const float *bp = b.data_ptr<float>(), *mp = mean.data_ptr<float>(), *rp = rstd.data_ptr<float>();
    float *dxp = dx.data_ptr<float>(), *pp = partial.data_ptr<float>();
    const auto rows = backward_kernel(width);
    blocks.run(total, [&](int64_t k, int64_t begin, int64_t end) {
      float* dw = pp + k * 2 * width;
      rows(gp, xp, wp, bp, mp, rp, dxp, dw, dw + width, begin, end, width);
    });
    auto sums = partial.sum(0);
    return {dx, sums[0], sums[1], at::Tensor()};
  }
};

bool fusable(const at::Tensor& x, const at::Tensor& w, const at::Tensor& b) {
  using sf_rssm::cpu_float;
  return cpu_float(x) && cpu_float(w) && cpu_float(b) && x.dim() >= 1 && x.size(-1) > 0 && w.dim() == 1 &&
         b.dim() == 1 && w.size(0) == x.size(-1) && b.size(0) == x.size(-1);
}

}  // namespace

extern "C" {

// silu(layer_norm(x, [width], w, b, eps)) as a new tensor, or null with the error's text in *error.
at::Tensor* sf_rssm_norm_silu(const at::Tensor* x, const at::Tensor* w, const at::Tensor* b, double eps,
                              const char** error) {
  return sf_rssm::new_tensor_or_error(error, [&] {
    return fusable(*x, *w, *b) ? NormSilu::apply(*x, *w, *b, eps)
                               : at::silu(at::layer_norm(*x, {x->size(-1)}, *w, *b, eps));
  });
}

// Which code a call with these tensors runs (for the tests): 0 libtorch's layer_norm and silu, 1 the portable
// rows, 2 the AVX2 rows.
int sf_rssm_norm_silu_path(const at::Tensor* x, const at::Tensor* w, const at::Tensor* b) {
  if (!fusable(*x, *w, *b)) return 0;
  return forward_kernel(x->size(-1)) == forward_rows ? 1 : 2;
}

}  // extern "C"
