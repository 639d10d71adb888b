#include "core/conv3x3_bf16.h"

#include <algorithm>
#include <cstring>

#include "core/error.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"
#include "core/tensor.h"

#if defined(__AVX512BF16__)
#include "core/detail/bf16_tile.h"
#endif

namespace evn {

namespace {
constexpr int64_t kMR = 8, kNR = 48;
int64_t padded_width(int64_t W) { return (W + kNR - 1) / kNR * kNR + 2; }
}  // namespace

std::vector<uint32_t> pack_conv3x3_weights_bf16(const float* w, int64_t M, int64_t C) {
  const int64_t C2 = (C + 1) / 2, panels = (M + kMR - 1) / kMR;
  std::vector<uint32_t> p(static_cast<size_t>(panels * 9 * C2 * kMR), 0u);
  for (int64_t m = 0; m < M; ++m)
    for (int64_t t = 0; t < 9; ++t)
      for (int64_t q = 0; q < C2; ++q) {
        const float lo = w[(m * C + 2 * q) * 9 + t], hi = 2 * q + 1 < C ? w[(m * C + 2 * q + 1) * 9 + t] : 0.f;
        p[static_cast<size_t>(((m / kMR * 9 + t) * C2 + q) * kMR + m % kMR)] =
            static_cast<uint32_t>(float_to_bf16(lo)) | (static_cast<uint32_t>(float_to_bf16(hi)) << 16);
      }
  return p;
}

#if defined(__AVX512BF16__)

bool conv3x3_direct_bf16_supported(const ConvShape& s) {
  return s.KH == 3 && s.KW == 3 && s.SH == 1 && s.SW == 1 && s.PH == 1 && s.PW == 1;
}

namespace {

using detail::interleave_pairs;
using detail::mask_n;

// X2 for one image (layout in the header), Wp = padded_width(W) words per row.
void pack_input(const float* x, int64_t C, int64_t H, int64_t W, uint32_t* X2) {
  const int64_t C2 = (C + 1) / 2, Wp = padded_width(W);
  parallel_for(0, C2 * (H + 2), 64, [&](int64_t r0, int64_t r1) {
    for (int64_t r = r0; r < r1; ++r) {
      const int64_t q = r % C2, yy = r / C2;
      uint32_t* row = X2 + (yy * C2 + q) * Wp;
      if (yy == 0 || yy == H + 1) {
        std::memset(row, 0, static_cast<size_t>(Wp) * 4);
        continue;
      }
      const float* lo = x + (2 * q * H + yy - 1) * W;
      const float* hi = 2 * q + 1 < C ? lo + H * W : nullptr;
      row[0] = 0;
      for (int64_t c = 0; c < W; c += 16) {
        const __mmask16 m = mask_n(W - c);
        const __m512 l = _mm512_maskz_loadu_ps(m, lo + c), h = hi ? _mm512_maskz_loadu_ps(m, hi + c) : _mm512_setzero_ps();
        _mm512_mask_storeu_epi32(row + 1 + c, m, interleave_pairs(l, h));
      }
      std::memset(row + 1 + W, 0, static_cast<size_t>(Wp - 1 - W) * 4);
    }
  });
}

// 8 output channels x n (<= 48) pixels of output row oh from column ow0.
inline void kernel(const uint32_t* X2, int64_t C2, int64_t Wp, const uint32_t* a, int64_t oh,
                   int64_t ow0, int64_t n, float* y, int64_t ldy, int64_t rows, const float* bias, bool relu) {
  detail::Tile8x48 tile;
  for (int t = 0; t < 9; ++t) {
    const uint32_t* b = X2 + (oh + t / 3) * C2 * Wp + ow0 + t % 3;
    for (int64_t q = 0; q < C2; ++q, a += kMR, b += Wp) tile.step(a, b);
  }
  tile.store(y, ldy, rows, n, bias, false, relu);
}

}  // namespace

void conv3x3_direct_bf16(const float* x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                         const float* bias, bool relu, float* y) {
  if (!conv3x3_direct_bf16_supported(s)) fail("conv3x3_direct_bf16", "needs 3x3, stride 1, padding 1");
  const int64_t C2 = (s.C + 1) / 2, H = s.H, W = s.W, Wp = padded_width(W);
  const int64_t panels = (M + kMR - 1) / kMR;
  if (wp.size() != static_cast<size_t>(panels * 9 * C2 * kMR))
    fail("conv3x3_direct_bf16", "packed weights have ", wp.size(), " words, expected ", panels * 9 * C2 * kMR);
  // The packed input lives in one block-cached buffer (TensorT storage): no page faults per call.
  TensorT<int32_t> buf = TensorT<int32_t>::empty({H + 2, C2, Wp});
  uint32_t* X2 = reinterpret_cast<uint32_t*>(buf.data());
  pack_input(x, s.C, H, W, X2);
  const int64_t chunks = (W + kNR - 1) / kNR;
  parallel_for(0, H * chunks, 2, [&](int64_t i0, int64_t i1) {
    for (int64_t it = i0; it < i1; ++it) {
      const int64_t oh = it / chunks, ow0 = it % chunks * kNR, n = std::min(kNR, W - ow0);
      for (int64_t p = 0; p < panels; ++p)
        kernel(X2, C2, Wp, wp.data() + p * 9 * C2 * kMR, oh, ow0, n, y + (p * kMR * H + oh) * W + ow0, H * W,
               std::min(kMR, M - p * kMR), bias ? bias + p * kMR : nullptr, relu);
    }
  });
}

#else

bool conv3x3_direct_bf16_supported(const ConvShape&) { return false; }

void conv3x3_direct_bf16(const float*, const ConvShape&, const std::vector<uint32_t>&, int64_t, const float*, bool,
                         float*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}

#endif

}  // namespace evn
