// The AVX2 + FMA row kernels of norm_silu.cpp, for widths that are a multiple of 8. Built with -mavx2 -mfma in a
// file of its own (no libtorch headers), and called only after the CPU was seen to have both.
//
// Rows go eight at a time: their per-row sums (mean, variance, the backward's two projections) are reduced
// together into one vector, since a row of 16 or 32 values alone is a chain of horizontal adds, a square root
// and a division that leaves the core idle.
#include <immintrin.h>

#include <cstdint>

namespace {

constexpr int64_t kRows = 8;

// Lane k holds the sum of the eight lanes of v[k].
__m256 lane_sums(const __m256 v[kRows]) {
  const __m256 ab = _mm256_hadd_ps(_mm256_hadd_ps(v[0], v[1]), _mm256_hadd_ps(v[2], v[3]));
  const __m256 cd = _mm256_hadd_ps(_mm256_hadd_ps(v[4], v[5]), _mm256_hadd_ps(v[6], v[7]));
  return _mm256_add_ps(_mm256_permute2f128_ps(ab, cd, 0x20), _mm256_permute2f128_ps(ab, cd, 0x31));
}

__m256 lane(__m256 v, int k) { return _mm256_permutevar8x32_ps(v, _mm256_set1_epi32(k)); }

// e^x to about 2 ulp: x = n ln 2 + r with |r| <= ln 2 / 2, Cephes' degree-7 polynomial for e^r, 2^n from the
// exponent bits. x is clamped to the range where 2^n is a normal float (NaN passes through: max and min return
// their second operand when one is NaN). A third of the instructions of libtorch's Sleef exp.
__m256 exp8(__m256 x) {
  x = _mm256_min_ps(_mm256_set1_ps(88.3762626647949f), _mm256_max_ps(_mm256_set1_ps(-87.3365478515625f), x));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 p = _mm256_set1_ps(1.9875691500e-4f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
  p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i bits = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
  return _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
}

__m256 sigmoid8(__m256 z) {
  const __m256 one = _mm256_set1_ps(1.0f);
  return _mm256_div_ps(one, _mm256_add_ps(one, exp8(_mm256_sub_ps(_mm256_setzero_ps(), z))));
}

// The forward of `rows` (at most 8) consecutive rows from x, writing y and each row's mean and 1/sqrt(var + eps).
void forward_block(const float* x, const float* w, const float* b, float* y, float* mean, float* rstd, int rows,
                   int64_t width, float eps) {
  const __m256 inverse_width = _mm256_set1_ps(1.0f / static_cast<float>(width));
  __m256 acc[kRows];
  for (int k = 0; k < kRows; ++k) {
    acc[k] = _mm256_setzero_ps();
    if (k < rows)
      for (int64_t j = 0; j < width; j += 8) acc[k] = _mm256_add_ps(acc[k], _mm256_loadu_ps(x + k * width + j));
  }
  const __m256 means = _mm256_mul_ps(lane_sums(acc), inverse_width);
  for (int k = 0; k < kRows; ++k) {
    const __m256 m = lane(means, k);
    acc[k] = _mm256_setzero_ps();
    if (k < rows)
      for (int64_t j = 0; j < width; j += 8) {
        const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(x + k * width + j), m);
        acc[k] = _mm256_fmadd_ps(d, d, acc[k]);
      }
  }
  const __m256 variances = _mm256_mul_ps(lane_sums(acc), inverse_width);
  const __m256 rstds =
      _mm256_div_ps(_mm256_set1_ps(1.0f), _mm256_sqrt_ps(_mm256_add_ps(variances, _mm256_set1_ps(eps))));
  alignas(32) float m_out[kRows], r_out[kRows];
  _mm256_store_ps(m_out, means);
  _mm256_store_ps(r_out, rstds);
  for (int k = 0; k < rows; ++k) {
    const __m256 m = lane(means, k), r = lane(rstds, k);
    for (int64_t j = 0; j < width; j += 8) {
      const __m256 xhat = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + k * width + j), m), r);
      const __m256 z = _mm256_fmadd_ps(xhat, _mm256_loadu_ps(w + j), _mm256_loadu_ps(b + j));
      _mm256_storeu_ps(y + k * width + j, _mm256_mul_ps(z, sigmoid8(z)));
    }
    mean[k] = m_out[k];
    rstd[k] = r_out[k];
  }
}

// The backward of `rows` (at most 8) rows: dx, and the rows' shares of dw and db added to dw, db.
void backward_block(const float* g, const float* x, const float* w, const float* b, const float* mean,
                    const float* rstd, float* dx, float* dw, float* db, int rows, int64_t width) {
  const __m256 one = _mm256_set1_ps(1.0f), inverse_width = _mm256_set1_ps(1.0f / static_cast<float>(width));
  alignas(32) float m_in[kRows] = {}, r_in[kRows] = {};
  for (int k = 0; k < rows; ++k) m_in[k] = mean[k], r_in[k] = rstd[k];
  const __m256 means = _mm256_load_ps(m_in), rstds = _mm256_load_ps(r_in);
  __m256 sum_dxhat[kRows], sum_dxhat_xhat[kRows];
  for (int k = 0; k < kRows; ++k) {
    sum_dxhat[k] = sum_dxhat_xhat[k] = _mm256_setzero_ps();
    if (k >= rows) continue;
    const __m256 m = lane(means, k), r = lane(rstds, k);
    for (int64_t j = 0; j < width; j += 8) {
      const int64_t at = k * width + j;
      const __m256 xhat = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + at), m), r);
      const __m256 wj = _mm256_loadu_ps(w + j);
      const __m256 z = _mm256_fmadd_ps(xhat, wj, _mm256_loadu_ps(b + j));
      const __m256 s = sigmoid8(z);
      // d silu(z) / dz = s (1 + z (1 - s))
      const __m256 dz =
          _mm256_mul_ps(_mm256_loadu_ps(g + at), _mm256_mul_ps(s, _mm256_fmadd_ps(z, _mm256_sub_ps(one, s), one)));
      _mm256_storeu_ps(dw + j, _mm256_fmadd_ps(dz, xhat, _mm256_loadu_ps(dw + j)));
      _mm256_storeu_ps(db + j, _mm256_add_ps(dz, _mm256_loadu_ps(db + j)));
      const __m256 dxhat = _mm256_mul_ps(dz, wj);
      sum_dxhat[k] = _mm256_add_ps(sum_dxhat[k], dxhat);
      sum_dxhat_xhat[k] = _mm256_fmadd_ps(dxhat, xhat, sum_dxhat_xhat[k]);
      _mm256_storeu_ps(dx + at, dxhat);
    }
  }
  const __m256 a = _mm256_mul_ps(lane_sums(sum_dxhat), inverse_width);
  const __m256 c = _mm256_mul_ps(lane_sums(sum_dxhat_xhat), inverse_width);
  for (int k = 0; k < rows; ++k) {
    const __m256 m = lane(means, k), r = lane(rstds, k), ak = lane(a, k), ck = lane(c, k);
    for (int64_t j = 0; j < width; j += 8) {
      const int64_t at = k * width + j;
      const __m256 xhat = _mm256_mul_ps(_mm256_sub_ps(_mm256_loadu_ps(x + at), m), r);
      const __m256 centred = _mm256_sub_ps(_mm256_sub_ps(_mm256_loadu_ps(dx + at), ak), _mm256_mul_ps(xhat, ck));
      _mm256_storeu_ps(dx + at, _mm256_mul_ps(r, centred));
    }
  }
}

int block_rows(int64_t r, int64_t end) { return static_cast<int>(end - r < kRows ? end - r : kRows); }

}  // namespace

namespace sf_rssm_avx2 {

void norm_silu_forward(const float* x, const float* w, const float* b, float* y, float* mean, float* rstd,
                       int64_t begin, int64_t end, int64_t width, float eps) {
  for (int64_t r = begin; r < end; r += kRows) {
    const int64_t at = r * width;
    forward_block(x + at, w, b, y + at, mean + r, rstd + r, block_rows(r, end), width, eps);
  }
}

void norm_silu_backward(const float* g, const float* x, const float* w, const float* b, const float* mean,
                        const float* rstd, float* dx, float* dw, float* db, int64_t begin, int64_t end, int64_t width) {
  for (int64_t r = begin; r < end; r += kRows) {
    const int64_t at = r * width;
    backward_block(g + at, x + at, w, b, mean + r, rstd + r, dx + at, dw, db, block_rows(r, end), width);
  }
}

}  // namespace sf_rssm_avx2
