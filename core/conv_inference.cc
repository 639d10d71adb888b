#include "core/conv_inference.h"

#include <algorithm>

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include "core/conv3x3_bf16.h"
#include "core/error.h"
#include "core/gemm.h"
#include "core/gemm_packed.h"
#include "core/gemm_packed_bf16.h"
#include "core/im2col.h"
#include "core/parallel.h"

namespace evn {

InferenceConv::InferenceConv(const Tensor& w, const Tensor& b, ConvEpilogue ep, Precision prec) : ep_(std::move(ep)) {
  check_ndim("InferenceConv", "weight", w, 4);
  M_ = w.dim(0);
  C_ = w.dim(1);
  k_ = w.dim(2);
  if (w.dim(3) != k_ || k_ % 2 == 0) fail("InferenceConv", "kernel must be odd and square, got ", shape_str(w.shape()));
  if (b.numel() && b.numel() != M_) fail("InferenceConv", "bias has ", b.numel(), " entries for ", M_, " outputs");
  if ((!ep_.scale.empty() && static_cast<int64_t>(ep_.scale.size()) != M_) ||
      (!ep_.shift.empty() && static_cast<int64_t>(ep_.shift.size()) != M_))
    fail("InferenceConv", "epilogue scale/shift sizes ", ep_.scale.size(), "/", ep_.shift.size(), " for ", M_, " outputs");
  w_.assign(w.data(), w.data() + w.numel());
  b_ = b.numel() ? std::vector<float>(b.data(), b.data() + b.numel()) : std::vector<float>(static_cast<size_t>(M_), 0.f);
  set_precision(prec);
}

float offset_from_fixed_point(__int128 sum, int64_t count) {
  if (count <= 0) return 0.f;
  return round_to_bf16(static_cast<float>(static_cast<double>(sum) / 1048576.0 / static_cast<double>(count)));
}

__int128 offset_row_sum(const float* p, int64_t n, const uint8_t* dirty, const int64_t* clean) {
  __int128 sum = 0;
  int64_t j = 0;
#if defined(__AVX512F__) && defined(__AVX512DQ__)
  // x * 2^20 is exact in fp32, and the conversion rounds to nearest even as llrint does.
  const __m512 lo = _mm512_set1_ps(-1073741824.f), hi = _mm512_set1_ps(1073741824.f), scale = _mm512_set1_ps(1048576.f);
  const __m512i cl = clean ? _mm512_set_epi64(clean[1], clean[0], clean[1], clean[0], clean[1], clean[0], clean[1], clean[0])
                           : _mm512_setzero_si512();
  __m512i acc = _mm512_setzero_si512();  // 8 lanes, each at most 2^50 a value: no overflow below 2^13 values a lane
  for (; j + 16 <= n; j += 16) {
    __m512 v = _mm512_loadu_ps(p + j);
    v = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask(v, v, _CMP_ORD_Q), v);  // NaN: 0
    v = _mm512_mul_ps(_mm512_min_ps(_mm512_max_ps(v, lo), hi), scale);
    __m512i a = _mm512_cvtps_epi64(_mm512_castps512_ps256(v));
    __m512i b = _mm512_cvtps_epi64(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1)));
    if (dirty) {
      const __mmask16 d = _mm_test_epi8_mask(_mm_loadu_si128(reinterpret_cast<const __m128i*>(dirty + j)),
                                             _mm_set1_epi8(static_cast<char>(0xff)));
      a = _mm512_mask_blend_epi64(static_cast<__mmask8>(d), cl, a);
      b = _mm512_mask_blend_epi64(static_cast<__mmask8>(d >> 8), cl, b);
    }
    acc = _mm512_add_epi64(acc, _mm512_add_epi64(a, b));
    if ((j & 8191) == 8176) {  // flush every 8192 values
      alignas(64) int64_t t[8];
      _mm512_store_si512(t, acc);
      for (int64_t v8 : t) sum += v8;
      acc = _mm512_setzero_si512();
    }
  }
  alignas(64) int64_t t[8];
  _mm512_store_si512(t, acc);
  for (int64_t v8 : t) sum += v8;
#endif
  for (; j < n; ++j) sum += !dirty || dirty[j] ? offset_fixed_point(p[j]) : clean[j % 2];
  return sum;
}

std::vector<float> channel_offsets(const float* x, int64_t C, int64_t H, int64_t W, const uint8_t* dirty,
                                   const float* pattern) {
  if (dirty && !pattern) fail("channel_offsets", "a dirty mask needs the pattern of the clean pixels");
  std::vector<float> mu(static_cast<size_t>(C));
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) {
      __int128 sum = 0;
      for (int64_t r = 0; r < H; r += kOffsetRowStride) {
        if (!dirty) {
          sum += offset_row_sum(x + (c * H + r) * W, W);
          continue;
        }
        const float* q = pattern + 4 * c + 2 * (r % 2);
        const int64_t clean[2] = {offset_fixed_point(q[0]), offset_fixed_point(q[1])};
        sum += offset_row_sum(x + (c * H + r) * W, W, dirty + r * W, clean);
      }
      mu[static_cast<size_t>(c)] = offset_from_fixed_point(sum, (H + kOffsetRowStride - 1) / kOffsetRowStride * W);
    }
  });
  return mu;
}

void InferenceConv::set_input_offsets(const float* mu) {
  off_.clear();
  bias_off_.clear();
  if (!mu || !takes_input_offsets()) return;
  if (wsum_.empty()) {
    wsum_.assign(static_cast<size_t>(M_ * C_), 0.0);
    for (int64_t i = 0; i < M_ * C_; ++i)
      for (int t = 0; t < 9; ++t) wsum_[static_cast<size_t>(i)] += w_[static_cast<size_t>(9 * i + t)];
  }
  off_.resize(static_cast<size_t>(C_));
  for (int64_t c = 0; c < C_; ++c) off_[static_cast<size_t>(c)] = round_to_bf16(mu[c]);
  bias_off_.resize(static_cast<size_t>(M_));
  for (int64_t m = 0; m < M_; ++m) {
    double b = b_[static_cast<size_t>(m)];
    for (int64_t c = 0; c < C_; ++c) b += wsum_[static_cast<size_t>(m * C_ + c)] * off_[static_cast<size_t>(c)];
    bias_off_[static_cast<size_t>(m)] = static_cast<float>(b);
  }
}

OutputStage InferenceConv::output_stage() const {
  OutputStage e;
  e.bias = off_.empty() ? b_.data() : bias_off_.data();
  e.in_offset = off_.empty() ? nullptr : off_.data();
  e.relu = ep_.relu;
  e.scale = ep_.scale.empty() ? nullptr : ep_.scale.data();
  e.shift = ep_.shift.empty() ? nullptr : ep_.shift.data();
  return e;
}

void InferenceConv::set_precision(Precision p) {
  prec_ = effective_precision(p);
  if (prec_ == Precision::kFp32) {  // packed on first use: a bf16 layer never reads them
    if (wp_.empty() && packed_gemm_available()) {
      wp_.resize(packed_a_floats(M_, C_ * k_ * k_));
      pack_a(Trans::kNo, M_, C_ * k_ * k_, w_.data(), C_ * k_ * k_, wp_.data());
    }
    if (wg_.packed.empty() && k_ == 3 && C_ >= kWinogradMinChannels && winograd_available())
      wg_ = winograd_weights(w_.data(), M_, C_);
  }
  wpb_.clear();
  wpd_.clear();
  wc16_ = WinogradC16Weights();
  off_.clear();
  bias_off_.clear();
  if (prec_ == Precision::kBf16) {
    wpb_.resize(packed_a_bf16_words(M_, C_ * k_ * k_));
    pack_a_bf16(Trans::kNo, M_, C_ * k_ * k_, w_.data(), C_ * k_ * k_, wpb_.data());
    if (k_ == 3 && conv3x3_direct_bf16_supported(ConvShape{C_, 3, 3, 3, 3, 1, 1, 1, 1}))
      wpd_ = pack_conv3x3_weights_bf16(w_.data(), M_, C_);
    if (k_ == 3 && C_ >= kWinogradMinChannels && C_ % 16 == 0 && M_ % 16 == 0 && winograd_c16_available())
      wc16_ = winograd_c16_weights(w_.data(), M_, C_);
  }
}

void InferenceConv::set_winograd4(bool on) {
  winograd4_on_ = on;
  if (on && wg4_.packed.empty() && !wg_.packed.empty()) wg4_ = winograd4_weights(w_.data(), M_, C_);
}

void InferenceConv::epilogue(float* y, int64_t ldy, int64_t n) const {
  for (int64_t m = 0; m < M_; ++m) {
    float* __restrict r = y + m * ldy;
    const float s = ep_.scale.empty() ? 1.f : ep_.scale[static_cast<size_t>(m)];
    const float t = ep_.shift.empty() ? 0.f : ep_.shift[static_cast<size_t>(m)];
    if (ep_.relu)
      for (int64_t j = 0; j < n; ++j) r[j] = s * std::max(r[j], 0.f) + t;
    else if (!ep_.scale.empty() || !ep_.shift.empty())
      for (int64_t j = 0; j < n; ++j) r[j] = s * r[j] + t;
  }
}

namespace {
template <int kSlot, class T = float>
std::vector<T>& scratch(size_t n) {
  thread_local std::vector<T> buf;
  if (buf.size() < n) buf.resize(n);
  return buf;
}
}  // namespace

void InferenceConv::forward(const float* x, int64_t H, int64_t W, float* y) const { forward_rows(x, H, W, 0, H, y); }

void InferenceConv::forward_rows(const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1, float* y) const {
  if (r0 < 0 || r1 < r0 || r1 > H) fail("InferenceConv::forward_rows", "rows [", r0, ", ", r1, ") outside [0, ", H, "]");
  if (uses_winograd4()) {
    winograd4_conv3x3_rows(wg4_, x, H, W, r0, r1, output_stage(), y);
    return;
  }
  if (uses_winograd()) {
    if (r0 % 2 || (r1 % 2 && r1 != H))
      fail("InferenceConv::forward_rows", "rows [", r0, ", ", r1, ") of a Winograd layer must start and end on a 2x2 tile (even rows)");
    if (prec_ == Precision::kBf16) winograd_c16_conv3x3_nchw_rows(wc16_, x, H, W, r0 / 2, (r1 + 1) / 2, output_stage(), y);
    else winograd_conv3x3_rows(wg_, x, H, W, r0 / 2, (r1 + 1) / 2, output_stage(), y);
    return;
  }
  const ConvShape s{C_, H, W, k_, k_, 1, 1, k_ / 2, k_ / 2};
  if (!wpd_.empty()) {
    conv3x3_direct_bf16_rows(x, s, wpd_, M_, output_stage(), r0, r1, y);
    return;
  }
  if (!off_.empty()) fail("InferenceConv::forward_rows", "input offsets set on a layer without the direct bf16 kernel");
  const int64_t K = s.K(), P = H * W, pb = r0 * W, pe = r1 * W;
  int64_t tile = std::clamp<int64_t>((192 * 1024 / 4) / std::max<int64_t>(K, 1) / kPackNR * kPackNR, 2 * kPackNR, 48 * kPackNR);
  if (wp_.empty() && wpb_.empty()) {
    // No packed kernel (a build without AVX-512): Eigen's result for a column depends on the
    // GEMM's shape, so every call computes the same whole tiles, anchored at pixel 0, into a
    // scratch block and keeps the requested pixels: a row range gets the dense values bit for bit.
    const int64_t first = pb / tile, last = pe > pb ? (pe - 1) / tile + 1 : first;
    parallel_for(first, last, 1, [&](int64_t t0, int64_t t1) {
      for (int64_t t = t0; t < t1; ++t) {
        const int64_t q0 = t * tile, q1 = std::min(P, q0 + tile), n = q1 - q0;
        auto& c = scratch<0>(static_cast<size_t>(K * n));
        auto& out = scratch<6>(static_cast<size_t>(M_ * n));
        if (k_ == 1) {
          for (int64_t k = 0; k < K; ++k) std::copy(x + k * P + q0, x + k * P + q1, c.data() + k * n);
        } else {
          im2col(x, s, q0, q1, c.data(), n);
        }
        for (int64_t m = 0; m < M_; ++m) std::fill(out.data() + m * n, out.data() + (m + 1) * n, b_[static_cast<size_t>(m)]);
        gemm_serial(Trans::kNo, Trans::kNo, M_, n, K, 1.f, w_.data(), K, c.data(), n, 1.f, out.data(), n);
        const int64_t a = std::max(q0, pb), b = std::min(q1, pe);
        for (int64_t m = 0; m < M_; ++m) std::copy(out.data() + m * n + (a - q0), out.data() + m * n + (b - q0), y + m * P + a);
        epilogue(y + a, P, b - a);
      }
    });
    return;
  }
  tile = std::max<int64_t>(1, std::min(tile, pe - pb));
  const int64_t nt = (pe - pb + tile - 1) / tile;
  parallel_for(0, nt, 1, [&](int64_t t0, int64_t t1) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t p0 = pb + t * tile, p1 = std::min(pe, p0 + tile), n = p1 - p0;
      if (!wpb_.empty()) {  // bf16: im2col fused into the packing
        auto& bp = scratch<5, uint32_t>(packed_b_bf16_words(K, n));
        if (k_ == 1) pack_b_bf16(Trans::kNo, K, n, x + p0, P, bp.data());
        else pack_b_bf16_im2col(x, s, p0, p1, bp.data());
        gemm_packed_bf16(M_, n, K, wpb_.data(), bp.data(), y + p0, P, b_.data(), false);
        epilogue(y + p0, P, n);
        continue;
      }
      const float* col;
      int64_t ldc;
      if (k_ == 1) {
        col = x + p0;
        ldc = P;
      } else {
        auto& c = scratch<0>(static_cast<size_t>(K * n));
        im2col(x, s, p0, p1, c.data(), n);
        col = c.data();
        ldc = n;
      }
      auto& bp = scratch<1>(packed_b_floats(K, n));
      pack_b(Trans::kNo, K, n, col, ldc, bp.data());
      gemm_packed(M_, n, K, wp_.data(), bp.data(), y + p0, P, b_.data(), false);
      epilogue(y + p0, P, n);
    }
  });
}

void InferenceConv::forward_pixels(const float* x, int64_t H, int64_t W, const std::vector<int32_t>& pix, float* y) const {
  if (!wpd_.empty()) {  // the dense kernel's own lane sums for these pixels
    conv3x3_direct_bf16_runs(x, ConvShape{C_, H, W, 3, 3, 1, 1, 1, 1}, wpd_, M_, output_stage(), pix, y);
    return;
  }
  if (!off_.empty()) fail("InferenceConv::forward_pixels", "input offsets set on a layer without the direct bf16 kernel");
  const int64_t K = C_ * k_ * k_, P = H * W, r = k_ / 2, npix = static_cast<int64_t>(pix.size());
  const int64_t tile = std::min<int64_t>(std::max<int64_t>(npix, 1), 24 * kPackNR);
  const int64_t nt = (npix + tile - 1) / tile;
  parallel_for(0, nt, 1, [&](int64_t t0, int64_t t1) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t q0 = t * tile, q1 = std::min(npix, q0 + tile), n = q1 - q0;
      // Gathered columns of the listed pixels, in the im2col row order (c, kh, kw). Pixels come in
      // runs along a row (events lie on edges), so each run is copied as contiguous segments.
      auto& col = scratch<2>(static_cast<size_t>(K * n));
      for (int64_t j = 0; j < n;) {
        const int64_t p = pix[static_cast<size_t>(q0 + j)], oy = p / W, ox = p % W;
        int64_t len = 1;
        while (j + len < n && pix[static_cast<size_t>(q0 + j + len)] == p + len && ox + len < W) ++len;
        for (int64_t c = 0; c < C_; ++c)
          for (int64_t kh = 0; kh < k_; ++kh) {
            const int64_t iy = oy + kh - r;
            const float* row = iy >= 0 && iy < H ? x + (c * H + iy) * W : nullptr;
            for (int64_t kw = 0; kw < k_; ++kw) {
              float* dst = col.data() + ((c * k_ + kh) * k_ + kw) * n + j;
              const int64_t ix0 = ox + kw - r;
              if (!row) {
                std::fill(dst, dst + len, 0.f);
                continue;
              }
              // Inside [0, W): copied; outside: the zero padding.
              const int64_t a = std::clamp<int64_t>(-ix0, 0, len), b = std::clamp<int64_t>(W - ix0, 0, len);
              // Plain loops: runs are short, a library call per segment would cost more than the copy.
              for (int64_t q = 0; q < a; ++q) dst[q] = 0.f;
              for (int64_t q = a; q < b; ++q) dst[q] = row[ix0 + q];
              for (int64_t q = std::max(a, b); q < len; ++q) dst[q] = 0.f;
            }
          }
        j += len;
      }
      auto& out = scratch<3>(static_cast<size_t>(M_ * n));
      if (!wpb_.empty()) {  // the dense path's words for the same pixel: the same sums
        auto& bp = scratch<6, uint32_t>(packed_b_bf16_words(K, n));
        pack_b_bf16(Trans::kNo, K, n, col.data(), n, bp.data());
        gemm_packed_bf16(M_, n, K, wpb_.data(), bp.data(), out.data(), n, b_.data(), false);
      } else if (!wp_.empty()) {
        auto& bp = scratch<4>(packed_b_floats(K, n));
        pack_b(Trans::kNo, K, n, col.data(), n, bp.data());
        gemm_packed(M_, n, K, wp_.data(), bp.data(), out.data(), n, b_.data(), false);
      } else {
        for (int64_t m = 0; m < M_; ++m) std::fill(out.begin() + m * n, out.begin() + (m + 1) * n, b_[static_cast<size_t>(m)]);
        gemm_serial(Trans::kNo, Trans::kNo, M_, n, K, 1.f, w_.data(), K, col.data(), n, 1.f, out.data(), n);
      }
      epilogue(out.data(), n, n);
      for (int64_t m = 0; m < M_; ++m)
        for (int64_t j = 0; j < n; ++j) y[m * P + pix[static_cast<size_t>(q0 + j)]] = out[static_cast<size_t>(m * n + j)];
    }
  });
}

void InferenceConv::forward_tiles(const float* x, int64_t H, int64_t W, const std::vector<int32_t>& tiles, float* y,
                                  bool pool2) const {
  if (!uses_winograd()) fail("InferenceConv::forward_tiles", "this ", k_, "x", k_, " layer with ", C_, " inputs runs direct: use forward_pixels");
  if (uses_winograd4()) fail("InferenceConv::forward_tiles", "this layer runs F(4x4, 3x3), which has no 2x2 tiles: set_winograd4(false)");
  OutputStage ep = output_stage();
  ep.pool2 = pool2;
  if (prec_ == Precision::kBf16) winograd_c16_conv3x3_nchw_tiles(wc16_, x, H, W, tiles, ep, y);
  else winograd_conv3x3_tiles(wg_, x, H, W, tiles, ep, y);
}

void InferenceConv::forward_pooled(const float* x, int64_t H, int64_t W, float* y) const { forward_rows_pooled(x, H, W, 0, H, y); }

void InferenceConv::forward_rows_pooled(const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1, float* y) const {
  if (!uses_winograd()) fail("InferenceConv::forward_rows_pooled", "the fused max-pool needs a Winograd layer; this ", k_, "x", k_, " layer with ", C_, " inputs runs direct");
  if (r0 < 0 || r1 < r0 || r1 > H || r0 % 2 || r1 % 2)
    fail("InferenceConv::forward_rows_pooled", "rows [", r0, ", ", r1, ") must be even and inside [0, ", H, "]");
  OutputStage ep = output_stage();
  ep.pool2 = true;
  if (uses_winograd4()) winograd4_conv3x3_rows(wg4_, x, H, W, r0, r1, ep, y);
  else if (prec_ == Precision::kBf16) winograd_c16_conv3x3_nchw_rows(wc16_, x, H, W, r0 / 2, r1 / 2, ep, y);
  else winograd_conv3x3_rows(wg_, x, H, W, r0 / 2, r1 / 2, ep, y);
}

std::vector<float> InferenceConv::pattern_response(const std::vector<float>& p) const {
  if (static_cast<int64_t>(p.size()) != 4 * C_)
    fail("InferenceConv", "pattern has ", p.size(), " values, expected 4 per input channel (", 4 * C_, ")");
  if (uses_winograd4()) fail("InferenceConv::pattern_response", "an F(4x4, 3x3) layer's response is 4-periodic: set_winograd4(false)");
  // The dense forward on a 6x6 patch of the pattern: the outputs at rows and columns 2..3 (one
  // Winograd tile, or four pixels) see no padding.
  const int64_t n = 6;
  std::vector<float> x(static_cast<size_t>(C_ * n * n)), y(static_cast<size_t>(M_ * n * n));
  for (int64_t c = 0; c < C_; ++c)
    for (int64_t r = 0; r < n; ++r)
      for (int64_t q = 0; q < n; ++q) x[static_cast<size_t>((c * n + r) * n + q)] = p[static_cast<size_t>(4 * c + 2 * (r % 2) + q % 2)];
  forward(x.data(), n, n, y.data());
  std::vector<float> out(static_cast<size_t>(4 * M_));
  for (int64_t m = 0; m < M_; ++m)
    for (int64_t r = 2; r < 4; ++r)
      for (int64_t q = 2; q < 4; ++q) out[static_cast<size_t>(4 * m + 2 * (r % 2) + q % 2)] = y[static_cast<size_t>((m * n + r) * n + q)];
  return out;
}

}  // namespace evn
