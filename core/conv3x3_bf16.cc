#include "core/conv3x3_bf16.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <type_traits>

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
// The direct forward's chunk of output pixels along a row: 48 (the 8 x 48 tile: 8 broadcasts and 3
// loads feed 24 dot products) or 32 (8 x 32: 16), rows split into as many 48-pixel chunks as leave
// an even number of 16-pixel vectors to 32-pixel chunks, so no chunk pads more than the row's last
// vector (256 = 4 x 48 + 2 x 32, 352 = 6 x 48 + 2 x 32, 176 = 3 x 48 + 32, 64 = 2 x 32). On the
// 2026-12-23 host (Zen 5) this runs conv1b at 256x256 2% faster than 32-pixel chunks
// (bench_engine BM_Conv layer 1, forward and grad-input). Every pixel's sum runs in the same order
// in either tile: the same bits.
int64_t padded_width(int64_t W) { return (W + 15) / 16 * 16 + 2; }  // room for a tile's tap offsets 0..2
// An X2 buffer of `rows` bordered rows. A tile loads whole 16-word vectors from its chunk's first
// pixel, so a chunk narrower than its tile (a row of at most 16 pixels, a short run of the sparse
// path) reads up to 32 words past its row: the next row's words, in lanes the store masks off, and
// past the last row the slack at the end.
TensorT<int32_t> x2_buffer(int64_t rows, int64_t C2, int64_t W) {
  return TensorT<int32_t>::empty({rows * C2 * padded_width(W) + 64});
}
int64_t wide_chunks(int64_t W) {  // the 48-pixel chunks of a row
  const int64_t v = (W + 15) / 16;
  int64_t a = v / 3;
  while (a > 0 && (v - 3 * a) % 2) --a;
  return a;
}
int64_t row_chunks(int64_t W) {
  const int64_t v = (W + 15) / 16, a = wide_chunks(W);
  return a + std::max<int64_t>((v - 3 * a + 1) / 2, a ? 0 : 1);
}
// Chunk j of a row: its first pixel and its width.
void row_chunk(int64_t W, int64_t j, int64_t& ow0, int64_t& n) {
  const int64_t a = wide_chunks(W);
  ow0 = j < a ? 48 * j : 48 * a + 32 * (j - a);
  n = std::min(j < a ? int64_t{48} : int64_t{32}, W - ow0);
}
}  // namespace

int64_t conv3x3_weights_bf16_words(int64_t M, int64_t C, bool transpose_flip) {
  const int64_t Mp = transpose_flip ? C : M, Cp = transpose_flip ? M : C;
  return (Mp + kMR - 1) / kMR * 9 * ((Cp + 1) / 2) * kMR;
}

void pack_conv3x3_weights_bf16(const float* w, int64_t M, int64_t C, bool transpose_flip, uint32_t* p) {
  // The packed convolution's outputs and inputs: (M, C), or (C, M) for the transposed one.
  const int64_t Mp = transpose_flip ? C : M, Cp = transpose_flip ? M : C;
  const int64_t C2 = (Cp + 1) / 2, panels = (Mp + kMR - 1) / kMR;
  // Every weight rounded once (a contiguous, vectorised pass), then laid out tap-major,
  // ht[t][m][c] = bf16(w[m][c][t]): a packed word's two halves (and, transposed, a panel's 8 rows)
  // are then neighbours in ht, so the packing below reads rows instead of gathering at stride 9.
  // Caller-owned buffers by pointer: a thread_local named in the tasks would be each worker's own.
  thread_local std::vector<uint16_t> h, ht;
  const size_t n = static_cast<size_t>(M * C * 9);
  if (h.size() < n) h.resize(n), ht.resize(n);
  floats_to_bf16(w, M * C * 9, h.data());
  const uint16_t* hw = h.data();
  uint16_t* htw = ht.data();
  parallel_for(0, M, 8, [&](int64_t m0, int64_t m1) {
    for (int64_t m = m0; m < m1; ++m)
      for (int64_t c = 0; c < C; ++c)
        for (int64_t t = 0; t < 9; ++t) htw[(t * M + m) * C + c] = hw[(m * C + c) * 9 + t];
  });
  // Panels in parallel, each writing its own words, [panel][tap][pair][row]: the training step
  // packs every layer's weights twice a step.
  parallel_for(0, panels, 1, [&](int64_t p0, int64_t p1) {
    for (int64_t pm = p0; pm < p1; ++pm)
      for (int64_t t = 0; t < 9; ++t) {
        uint32_t* k = p + (pm * 9 + t) * C2 * kMR;  // [pair][row]
        if (!transpose_flip) {
          // Row r: output m = pm 8 + r, its channel pairs (2q, 2q + 1) side by side in ht[t][m].
          for (int64_t r = 0; r < kMR; ++r) {
            const int64_t m = pm * kMR + r;
            if (m >= M) {
              for (int64_t q = 0; q < C2; ++q) k[q * kMR + r] = 0u;
              continue;
            }
            const uint16_t* row = htw + (t * M + m) * C;
            for (int64_t q = 0; q < C / 2; ++q) k[q * kMR + r] = row[2 * q] | uint32_t{row[2 * q + 1]} << 16;
            if (C % 2) k[(C2 - 1) * kMR + r] = row[C - 1];
          }
        } else {
          // w'[c][m][t] = w[m][c][8 - t]: pair q holds inputs m = 2q, 2q + 1, whose rows of ht[8 - t]
          // hold the panel's 8 outputs c side by side.
          const int64_t c0 = pm * kMR, live = std::min(kMR, C - c0);
          for (int64_t q = 0; q < C2; ++q) {
            const uint16_t* lo = htw + ((8 - t) * M + 2 * q) * C + c0;
            const uint16_t* hi = 2 * q + 1 < M ? lo + C : nullptr;
            uint32_t* o = k + q * kMR;
            for (int64_t r = 0; r < live; ++r) o[r] = lo[r] | (hi ? uint32_t{hi[r]} << 16 : 0u);
            for (int64_t r = live; r < kMR; ++r) o[r] = 0u;
          }
        }
      }
  });
}

std::vector<uint32_t> pack_conv3x3_weights_bf16(const float* w, int64_t M, int64_t C, bool transpose_flip) {
  std::vector<uint32_t> p(static_cast<size_t>(conv3x3_weights_bf16_words(M, C, transpose_flip)));
  pack_conv3x3_weights_bf16(w, M, C, transpose_flip, p.data());
  return p;
}

#if defined(__AVX512BF16__)

bool conv3x3_direct_bf16_supported(const ConvShape& s) {
  return s.KH == 3 && s.KW == 3 && s.SH == 1 && s.SW == 1 && s.PH == 1 && s.PW == 1;
}

namespace {

using detail::interleave_pairs;
using detail::mask_n;
using detail::pack_rows_transposed;
using detail::transpose16;

// The source kinds, dispatched once per packing call (the loops then have no branches).
enum class SrcKind { kF32, kF32Affine, kBf16, kBf16Affine };
SrcKind kind_of(const Bf16Source& x) {
  if (x.h) return x.scale ? SrcKind::kBf16Affine : SrcKind::kBf16;
  return x.scale ? SrcKind::kF32Affine : SrcKind::kF32;
}
template <class F>
void dispatch(const Bf16Source& x, F&& f) {
  switch (kind_of(x)) {
    case SrcKind::kF32: return f(std::integral_constant<SrcKind, SrcKind::kF32>{});
    case SrcKind::kF32Affine: return f(std::integral_constant<SrcKind, SrcKind::kF32Affine>{});
    case SrcKind::kBf16: return f(std::integral_constant<SrcKind, SrcKind::kBf16>{});
    case SrcKind::kBf16Affine: return f(std::integral_constant<SrcKind, SrcKind::kBf16Affine>{});
  }
}

// 16 values of plane c of x from value `at` on, lanes in m (the others zero, also through the
// affine: the convolution's zero border stays zero). Masked lanes are never touched, so `at` may
// point before the plane (the left border); the address is formed as an integer.
template <SrcKind K>
inline __m512 load16(const Bf16Source& x, int64_t c, int64_t at, __mmask16 m) {
  __m512 v;
  if constexpr (K == SrcKind::kBf16 || K == SrcKind::kBf16Affine) {
    const auto* p = reinterpret_cast<const uint16_t*>(reinterpret_cast<uintptr_t>(x.h) + at * 2);
    v = _mm512_castsi512_ps(_mm512_slli_epi32(_mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(m, p)), 16));
  } else {
    v = _mm512_maskz_loadu_ps(m, reinterpret_cast<const float*>(reinterpret_cast<uintptr_t>(x.f) + at * 4));
  }
  if constexpr (K == SrcKind::kF32Affine || K == SrcKind::kBf16Affine)
    v = _mm512_maskz_fmadd_ps(m, v, _mm512_set1_ps(x.scale[c]), _mm512_set1_ps(x.shift[c]));
  return v;
}

// X2 for one image (layout in the header), Wp = padded_width(W) words per row: bordered rows
// [y0, y1) of the H + 2 (row 0 and H + 1 the zero border), stored from X2 on.
// Items [i0, i1) of the (row, channel pair) rows of X2 from bordered row y0 on; serial.
void pack_items(const Bf16Source& x, int64_t C, int64_t H, int64_t W, int64_t y0, int64_t i0, int64_t i1, uint32_t* X2) {
  const int64_t C2 = (C + 1) / 2, Wp = padded_width(W);
  dispatch(x, [&](auto kind) {
    constexpr SrcKind K = decltype(kind)::value;
    for (int64_t r = i0; r < i1; ++r) {
      const int64_t q = r % C2, yy = y0 + r / C2;
      uint32_t* row = X2 + ((yy - y0) * C2 + q) * Wp;
      const bool hi = 2 * q + 1 < C;
      // The border's pair word: zero, or the channels' pad values (OutputStage::in_offset).
      const uint32_t edge = x.pad ? static_cast<uint32_t>(float_to_bf16(x.pad[2 * q])) |
                                        (hi ? static_cast<uint32_t>(float_to_bf16(x.pad[2 * q + 1])) << 16 : 0u)
                                  : 0u;
      if (yy == 0 || yy == H + 1) {
        std::fill_n(row, Wp, edge);
        continue;
      }
      const int64_t lo = (2 * q * H + yy - 1) * W;
      row[0] = edge;
      if constexpr (K == SrcKind::kBf16) {
        // The bits as they are, 32 pixels a step: the two channels' halves interleaved by two
        // word permutes (full stores but at the row's end).
        const __m512i lo_idx = _mm512_set_epi16(47, 15, 46, 14, 45, 13, 44, 12, 43, 11, 42, 10, 41, 9, 40, 8, 39, 7, 38, 6,
                                                37, 5, 36, 4, 35, 3, 34, 2, 33, 1, 32, 0);
        const __m512i hi_idx = _mm512_add_epi16(lo_idx, _mm512_set1_epi16(16));
        for (int64_t c = 0; c < W; c += 32) {
          const int64_t left = W - c;
          const __mmask32 m = left >= 32 ? ~__mmask32{0} : static_cast<__mmask32>((uint64_t{1} << left) - 1);
          const __m512i l = _mm512_maskz_loadu_epi16(m, x.h + lo + c);
          const __m512i h = hi ? _mm512_maskz_loadu_epi16(m, x.h + lo + H * W + c) : _mm512_setzero_si512();
          const __m512i a = _mm512_permutex2var_epi16(l, lo_idx, h), b = _mm512_permutex2var_epi16(l, hi_idx, h);
          if (left >= 32) {
            _mm512_storeu_si512(row + 1 + c, a);
            _mm512_storeu_si512(row + 17 + c, b);
          } else {
            _mm512_mask_storeu_epi32(row + 1 + c, mask_n(left), a);
            if (left > 16) _mm512_mask_storeu_epi32(row + 17 + c, mask_n(left - 16), b);
          }
        }
      } else {
        for (int64_t c = 0; c < W; c += 16) {
          const __mmask16 m = mask_n(W - c);
          const __m512 l = load16<K>(x, 2 * q, lo + c, m);
          const __m512 h = hi ? load16<K>(x, 2 * q + 1, lo + H * W + c, m) : _mm512_setzero_ps();
          _mm512_mask_storeu_epi32(row + 1 + c, m, interleave_pairs(l, h));
        }
      }
      std::fill_n(row + 1 + W, Wp - 1 - W, edge);
    }
  });
}

void pack_input(const Bf16Source& x, int64_t C, int64_t H, int64_t W, int64_t y0, int64_t y1, uint32_t* X2) {
  parallel_for(0, (C + 1) / 2 * (y1 - y0), 64,
               [&](int64_t i0, int64_t i1) { pack_items(x, C, H, W, y0, i0, i1, X2); });
}

// Output rows [r0, r1) in bands, parallel over bands: each task packs its band's bordered input
// rows (the band and a row either side) into its own buffer, which stays in L2 while the band's
// kernels read it, and calls chunk(X2, y0, oh, j) for every chunk j of every row oh of the band
// (X2 holding bordered rows from y0 on). A whole-image X2 went out to memory and back: 16% of
// conv1b's forward at 256x256. The bits do not depend on the bands: each chunk sums as before.
template <class F>
void banded(const Bf16Source& x, const ConvShape& s, int64_t r0, int64_t r1, F&& chunk) {
  const int64_t row_words = (s.C + 1) / 2 * padded_width(s.W), rows = r1 - r0, chunks = row_chunks(s.W);
  // About 512 KiB of packed rows per band, and at least 4 bands per thread where the rows allow.
  const int64_t fit = std::clamp<int64_t>((int64_t{1} << 17) / row_words - 2, 2, 32);
  const int64_t band = std::max<int64_t>(1, std::min(fit, rows / (4 * num_threads())));
  parallel_for(0, (rows + band - 1) / band, 1, [&](int64_t b0, int64_t b1) {
    thread_local std::vector<uint32_t> buf;  // grows once per thread: no fresh pages per call
    for (int64_t b = b0; b < b1; ++b) {
      const int64_t a = r0 + b * band, c = std::min(r1, a + band);
      const size_t need = static_cast<size_t>((c - a + 2) * row_words + 64);  // + x2_buffer's slack
      if (buf.size() < need) buf.resize(need);
      pack_items(x, s.C, s.H, s.W, a, 0, (s.C + 1) / 2 * (c - a + 2), buf.data());
      for (int64_t oh = a; oh < c; ++oh)
        for (int64_t j = 0; j < chunks; ++j) chunk(buf.data(), a, oh, j);
    }
  });
}

// 8 output channels x n (<= 16 NV) pixels of output row oh from column ow0.
// With y16: bf16 bits there instead of fp32 at y, and the rows' sums and sums of squares at st.
template <int NV>
inline void kernel(const uint32_t* X2, int64_t C2, int64_t Wp, const uint32_t* a, int64_t oh,
                   int64_t ow0, int64_t n, float* y, int64_t ldy, int64_t rows, const float* bias, bool relu,
                   uint16_t* y16, float* st, const float* scale, const float* shift) {
  detail::Tile8xN<NV> tile;
  for (int t = 0; t < 9; ++t) {
    const uint32_t* b = X2 + (oh + t / 3) * C2 * Wp + ow0 + t % 3;
    for (int64_t q = 0; q < C2; ++q, a += kMR, b += Wp) tile.step(a, b);
  }
  if (y16) tile.store_bf16_stats(y16, ldy, rows, n, bias, relu, st);
  else tile.store(y, ldy, rows, n, bias, false, relu, scale, shift);
}

}  // namespace

bool conv3x3_weight_grad_bf16_supported(const ConvShape& s) { return conv3x3_direct_bf16_supported(s) && s.W >= 2; }

namespace {
// 16 pair words of row `row` (a value offset) of plane c from column col0 on: (x[col0 + 2q],
// x[col0 + 2q + 1]), zero outside [0, W) (col0 may be -1: the left border).
template <SrcKind K>
inline __m512i row_pairs_window(const Bf16Source& x, int64_t c, int64_t row, int64_t col0, int64_t W) {
  const int64_t a = std::max<int64_t>(0, -col0), b = std::min<int64_t>(32, W - col0);
  if constexpr (K == SrcKind::kBf16) {  // the bits as they are: one 32-lane load
    const __mmask32 m = b > a ? static_cast<__mmask32>(((uint64_t{1} << b) - 1) & ~((uint64_t{1} << a) - 1)) : __mmask32{0};
    return _mm512_maskz_loadu_epi16(m, reinterpret_cast<const uint16_t*>(reinterpret_cast<uintptr_t>(x.h) + (row + col0) * 2));
  } else {
    const __mmask16 lo = b > a ? static_cast<__mmask16>(mask_n(std::min<int64_t>(b, 16)) & ~mask_n(a)) : __mmask16{0};
    const __mmask16 hi = b > 16 ? static_cast<__mmask16>(mask_n(b - 16) & ~mask_n(a - 16)) : __mmask16{0};
    const __m512 l = load16<K>(x, c, row + col0, lo), h = load16<K>(x, c, row + col0 + 16, hi);
    return (__m512i)_mm512_cvtne2ps_pbh(h, l);
  }
}
}  // namespace

void conv3x3_weight_grad_bf16(const float* x, const float* dz, int64_t N, const ConvShape& s, int64_t M, float* dw) {
  conv3x3_weight_grad_bf16(Bf16Source(x), Bf16Source(dz), N, s, M, dw);
}

void conv3x3_weight_grad_bf16(const Bf16Source& x, const Bf16Source& dz, int64_t N, const ConvShape& s, int64_t M,
                              float* dw) {
  if (!conv3x3_weight_grad_bf16_supported(s)) fail("conv3x3_weight_grad_bf16", "needs 3x3, stride 1, padding 1 and W >= 2; got C ", s.C, " W ", s.W);
  if (dz.scale) fail("conv3x3_weight_grad_bf16", "dz through an affine is not supported");
  // Columns: the channels of whole 16-channel runs (F of them) as (tap, channel), j = t F + c, read
  // in place from the pair layouts below (Cs = F channels a pair); the R remaining channels (C % 16:
  // the 17-channel first layer's event mask) as j = 9 F + t R + (c - F), built per output pixel pair
  // into XR (Wr = 9 R rounded up to 16 words) once per image, straight from x.
  const int64_t C = s.C, H = s.H, W = s.W, np = (W + 1) / 2, npE = np + 1, F = C / 16 * 16, R = C - F;
  const int64_t Cs = F, Wr = (9 * R + 15) / 16 * 16, Jp = 9 * F + Wr;  // Jp: columns of a partial row
  const int64_t panels = (M + kMR - 1) / kMR, jfull = 9 * F / kNR, jblocks = jfull + (Wr + kNR - 1) / kNR;
  // Row groups: fixed by the shape (so the bits do not depend on the thread count), about 2048
  // pixels or more each, at most 8: enough tasks for the threads, few partials to sum.
  const int64_t G = std::clamp<int64_t>(H * W / 2048, 1, std::min<int64_t>(8, H));
  // Pair layouts of one image: XO[1 + y][i][c] = (x[c][y][2i], x[c][y][2i + 1]) and XE the same
  // one pixel to the left, (x[c][y][2i - 1], x[c][y][2i]); rows 0 and H + 1 zero. Tap kw reads
  // XE at i = p (kw 0), XO at p (kw 1), XE at p + 1 (kw 2) for output pixels (2p, 2p + 1).
  TensorT<int32_t> xe_buf = TensorT<int32_t>::empty({H + 2, npE, Cs}), xo_buf = TensorT<int32_t>::empty({H + 2, npE, Cs});
  TensorT<int32_t> xr_buf = TensorT<int32_t>::empty({R ? H : 0, np, Wr});  // XR[oh][i][t R + c - F], zero padded
  TensorT<int32_t> dz_buf = TensorT<int32_t>::empty({panels, H, np, kMR});
  uint32_t* XE = reinterpret_cast<uint32_t*>(xe_buf.data());
  uint32_t* XO = reinterpret_cast<uint32_t*>(xo_buf.data());
  uint32_t* XR = reinterpret_cast<uint32_t*>(xr_buf.data());
  uint32_t* DZ = reinterpret_cast<uint32_t*>(dz_buf.data());
  std::vector<Tensor> partial;
  // Not zero-filled: each group's tile of the first image is stored, the later images' add to it.
  for (int64_t g = 0; g < G; ++g) partial.push_back(Tensor::empty({panels * kMR, Jp}));
  for (int64_t n = 0; n < N; ++n) {
    const Bf16Source xn = x.offset(n * C * H * W);
    parallel_for(0, H + 2, 4, [&](int64_t y0, int64_t y1) {
      for (int64_t yy = y0; yy < y1; ++yy) {
        uint32_t* xo = XO + yy * npE * Cs;
        uint32_t* xe = XE + yy * npE * Cs;
        if (yy == 0 || yy == H + 1) {
          std::memset(xo, 0, static_cast<size_t>(npE * Cs) * 4);
          std::memset(xe, 0, static_cast<size_t>(npE * Cs) * 4);
          continue;
        }
        dispatch(xn, [&](auto kind) {
          constexpr SrcKind K = decltype(kind)::value;
          // XE beside XO from the same registers, the same bf16 halves one pixel over: XE[i] = (high
          // half of XO[i - 1], low half of XO[i]), XO[-1] = 0 (the left border).
          for (int64_t c0 = 0; c0 < Cs; c0 += 16) {
            __m512i prev = _mm512_setzero_si512();
            for (int64_t i0 = 0; i0 < npE; i0 += 16) {
              __m512i r[16];
              for (int k = 0; k < 16; ++k) r[k] = row_pairs_window<K>(xn, c0 + k, ((c0 + k) * H + yy - 1) * W, 2 * i0, W);
              transpose16(r);
              for (int64_t k = 0; k < std::min<int64_t>(16, npE - i0); ++k) {
                _mm512_storeu_si512(xo + (i0 + k) * Cs + c0, r[k]);
                _mm512_storeu_si512(xe + (i0 + k) * Cs + c0, _mm512_or_si512(_mm512_srli_epi32(prev, 16), _mm512_slli_epi32(r[k], 16)));
                prev = r[k];
              }
            }
          }
        });
      }
    });
    if (R)
      // XR[oh][i][j] for j = t R + c - F: the pair word tap t = (kh, kw) reads for output pixels
      // (2i, 2i + 1), (x[c][oh + kh - 1][2i + kw - 1], x[c][oh + kh - 1][2i + kw]), zero outside the
      // map. Sixteen pairs at a time: column j over them is one row_pairs_window (16 consecutive
      // pair words), and a 16 x 16 transpose per 16 columns turns them into the pairs' rows.
      parallel_for(0, H, 4, [&](int64_t r0, int64_t r1) {
        dispatch(xn, [&](auto kind) {
          constexpr SrcKind K = decltype(kind)::value;
          for (int64_t oh = r0; oh < r1; ++oh)
            for (int64_t i0 = 0; i0 < np; i0 += 16)
              for (int64_t j0 = 0; j0 < Wr; j0 += 16) {
                __m512i r[16];
                for (int k = 0; k < 16; ++k) {
                  const int64_t j = j0 + k, t = j / R, c = F + j % R, iy = oh + t / 3 - 1;
                  r[k] = j < 9 * R && iy >= 0 && iy < H
                             ? row_pairs_window<K>(xn, c, (c * H + iy) * W, 2 * i0 + t % 3 - 1, W)
                             : _mm512_setzero_si512();
                }
                transpose16(r);
                uint32_t* xr = XR + (oh * np + i0) * Wr + j0;
                for (int64_t k = 0; k < std::min<int64_t>(16, np - i0); ++k) _mm512_storeu_si512(xr + k * Wr, r[k]);
              }
        });
      });
    parallel_for(0, panels * H, 16, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const int64_t pm = r / H, oh = r % H;
        const int64_t at = n * M * H * W + (pm * kMR * H + oh) * W, rows = std::min(kMR, M - pm * kMR);
        if (dz.h) pack_rows_transposed(dz.h + at, H * W, rows, W, DZ + r * np * kMR, kMR);
        else pack_rows_transposed(dz.f + at, H * W, rows, W, DZ + r * np * kMR, kMR);
      }
    });
    parallel_for(0, G * jblocks, 1, [&](int64_t t0, int64_t t1) {
      for (int64_t task = t0; task < t1; ++task) {
        const int64_t g = task / jblocks, jb = task % jblocks, g0 = H * g / G, g1 = H * (g + 1) / G;
        float* out = partial[static_cast<size_t>(g)].data() + jb * kNR;
        auto rows_of = [&](int64_t pm) { return std::min(kMR, M - pm * kMR); };  // a panel's live rows
        // The tiles sum the group's rows in registers (one store per panel and image): on small
        // maps a row is only np pair steps, too few to pay for a store and reload each.
        if (jb >= jfull) {  // the remaining channels' columns, from XR
          const int64_t width = std::min(kNR, Jp - jb * kNR);
          const uint32_t* xr = XR + (jb - jfull) * kNR;
          if (width == 16) {
            // Two panels a pass (16 accumulators): one b load would otherwise feed only 8 dot products.
            for (int64_t pm = 0; pm < panels; pm += 2) {
              const bool two = pm + 1 < panels;
              detail::Tile8xN<1> ta, tb;
              const uint32_t* a0 = DZ + (pm * H + g0) * np * kMR;
              const uint32_t* a1 = two ? DZ + ((pm + 1) * H + g0) * np * kMR : a0;
              const uint32_t* b = xr + g0 * np * Wr;
              for (int64_t q = 0; q < (g1 - g0) * np; ++q, a0 += kMR, a1 += kMR, b += Wr) {
                const __m512bh bv = (__m512bh)_mm512_loadu_si512(b);
                ta.step_loaded(a0, bv);
                tb.step_loaded(a1, bv);
              }
              ta.store(out + pm * kMR * Jp, Jp, rows_of(pm), 16, nullptr, n > 0, false);
              if (two) tb.store(out + (pm + 1) * kMR * Jp, Jp, rows_of(pm + 1), 16, nullptr, n > 0, false);
            }
            continue;
          }
          auto pass = [&](auto nv) {
            constexpr int NV = decltype(nv)::value;
            for (int64_t pm = 0; pm < panels; ++pm) {
              detail::Tile8xN<NV> tile;
              const uint32_t* a = DZ + (pm * H + g0) * np * kMR;
              const uint32_t* b = xr + g0 * np * Wr;
              for (int64_t q = 0; q < (g1 - g0) * np; ++q, a += kMR, b += Wr) tile.step(a, b);
              tile.store(out + pm * kMR * Jp, Jp, rows_of(pm), 16 * NV, nullptr, n > 0, false);
            }
          };
          if (width == 48) pass(std::integral_constant<int, 3>{});
          else pass(std::integral_constant<int, 2>{});
          continue;
        }
        const uint32_t* src[3];
        int64_t kh[3];
        for (int v = 0; v < 3; ++v) {
          const int64_t j = jb * kNR + 16 * v, t = j / F, c0 = j % F, kw = t % 3;
          kh[v] = t / 3;
          src[v] = (kw == 1 ? XO : XE) + (kw == 2 ? Cs : 0) + c0;
        }
        for (int64_t pm = 0; pm < panels; ++pm) {
          detail::Tile8x48 tile;
          const uint32_t* a = DZ + (pm * H + g0) * np * kMR;  // the group's rows are contiguous
          for (int64_t oh = g0; oh < g1; ++oh) {
            const uint32_t* b0 = src[0] + (oh + kh[0]) * npE * Cs;
            const uint32_t* b1 = src[1] + (oh + kh[1]) * npE * Cs;
            const uint32_t* b2 = src[2] + (oh + kh[2]) * npE * Cs;
            for (int64_t p = 0; p < np; ++p, a += kMR, b0 += Cs, b1 += Cs, b2 += Cs) tile.step(a, b0, b1, b2);
          }
          tile.store(out + pm * kMR * Jp, Jp, rows_of(pm), kNR, nullptr, n > 0, false);
        }
      }
    });
  }
  // dw[m][c][t] = sum of the groups' partials in group order, from the columns.
  // Groups outer, channels inner: the channels' sums run side by side in vector lanes (one chain of
  // G dependent adds per element, as before, instead of C x 9 chains in a row).
  parallel_for(0, M, 4, [&](int64_t m0, int64_t m1) {
    std::vector<float> v(static_cast<size_t>(C));
    for (int64_t m = m0; m < m1; ++m)
      for (int64_t t = 0; t < 9; ++t) {
        std::fill(v.begin(), v.end(), 0.f);
        for (int64_t g = 0; g < G; ++g) {
          const float* pg = partial[static_cast<size_t>(g)].data() + m * Jp;
          for (int64_t c = 0; c < F; ++c) v[static_cast<size_t>(c)] += pg[t * F + c];
          for (int64_t c = F; c < C; ++c) v[static_cast<size_t>(c)] += pg[9 * F + t * R + (c - F)];
        }
        for (int64_t c = 0; c < C; ++c) dw[(m * C + c) * 9 + t] = v[static_cast<size_t>(c)];
      }
  });
}

namespace {
// Output pixels (oh, [ow0, ow0 + n)) of one image for every panel, n <= 48 (the 8 x 48 tile past 32
// pixels, the 8 x 32 one up to it); X2 holds bordered rows from y0 on. The optional per-channel
// affine is applied in the tile's registers as it is stored.
// With y16 (and st [M][2]): the training epilogue instead (bf16 bits, and per channel the chunk's
// sum and sum of squares); ep then only gives bias and relu.
void direct_chunk(const uint32_t* X2, int64_t y0, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                  const OutputStage& ep, int64_t oh, int64_t ow0, int64_t n, float* y, uint16_t* y16 = nullptr,
                  float* st = nullptr) {
  const int64_t C2 = (s.C + 1) / 2, H = s.H, W = s.W, Wp = padded_width(W), panels = (M + kMR - 1) / kMR;
  auto run = n > 32 ? kernel<3> : kernel<2>;
  const uint32_t* X2r = X2 + (oh - y0) * C2 * Wp;  // bordered rows oh .. oh + 2: what this row reads
  for (int64_t p = 0; p < panels; ++p) {
    const int64_t rows = std::min(kMR, M - p * kMR), at = (p * kMR * H + oh) * W + ow0;
    float* yp = y16 ? nullptr : y + at;
    run(X2r, C2, Wp, wp.data() + p * 9 * C2 * kMR, 0, ow0, n, yp, H * W, rows, ep.bias ? ep.bias + p * kMR : nullptr,
        ep.relu, y16 ? y16 + at : nullptr, st ? st + 2 * p * kMR : nullptr,
        !y16 && ep.scale ? ep.scale + p * kMR : nullptr, !y16 && ep.shift ? ep.shift + p * kMR : nullptr);
  }
}

void check_weights(const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M) {
  if (!conv3x3_direct_bf16_supported(s)) fail("conv3x3_direct_bf16", "needs 3x3, stride 1, padding 1");
  const int64_t need = conv3x3_weights_bf16_words(M, s.C);
  if (wp.size() < static_cast<size_t>(need))
    fail("conv3x3_direct_bf16", "packed weights have ", wp.size(), " words, expected at least ", need);
}
}  // namespace

namespace {
void direct_rows(const Bf16Source& x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                 const OutputStage& ep, int64_t r0, int64_t r1, float* y) {
  check_weights(s, wp, M);
  const int64_t H = s.H, W = s.W;
  if (r0 < 0 || r1 < r0 || r1 > H) fail("conv3x3_direct_bf16", "rows [", r0, ", ", r1, ") outside [0, ", H, "]");
  if (r1 == r0) return;
  banded(x, s, r0, r1, [&](const uint32_t* X2, int64_t y0, int64_t oh, int64_t j) {
    int64_t ow0, n;
    row_chunk(W, j, ow0, n);
    direct_chunk(X2, y0, s, wp, M, ep, oh, ow0, n, y);
  });
}
}  // namespace

namespace {
// The inference source: x itself, or x - ep.in_offset through the packing's affine (scale 1), the
// border read as -in_offset. aff holds the affine's arrays for the call.
Bf16Source offset_source(const float* x, int64_t C, const OutputStage& ep, std::vector<float>& aff) {
  if (!ep.in_offset) return Bf16Source(x);
  aff.assign(static_cast<size_t>(2 * C), 1.f);
  for (int64_t c = 0; c < C; ++c) aff[static_cast<size_t>(C + c)] = -ep.in_offset[c];
  Bf16Source src(x, aff.data(), aff.data() + C);
  src.pad = aff.data() + C;
  return src;
}
}  // namespace

void conv3x3_direct_bf16_rows(const float* x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                              const OutputStage& ep, int64_t r0, int64_t r1, float* y) {
  std::vector<float> aff;
  direct_rows(offset_source(x, s.C, ep, aff), s, wp, M, ep, r0, r1, y);
}

void conv3x3_direct_bf16(const float* x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                         const float* bias, bool relu, float* y) {
  conv3x3_direct_bf16(Bf16Source(x), s, wp, M, bias, relu, y);
}

void conv3x3_direct_bf16(const Bf16Source& x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                         const float* bias, bool relu, float* y) {
  OutputStage ep;
  ep.bias = bias;
  ep.relu = relu;
  direct_rows(x, s, wp, M, ep, 0, s.H, y);
}

void conv3x3_direct_bf16_stats(const Bf16Source& x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                               const float* bias, bool relu, uint16_t* y16, double* sums) {
  check_weights(s, wp, M);
  const int64_t H = s.H, W = s.W;
  const int64_t chunks = row_chunks(W), items = H * chunks;
  // Every (row, chunk) item writes its own [M][2] partials (each written once), summed below in
  // item order: the same bits at any thread count.
  Tensor part = sums ? Tensor::empty({items, M, 2}) : Tensor();
  OutputStage ep;
  ep.bias = bias;
  ep.relu = relu;
  banded(x, s, 0, H, [&](const uint32_t* X2, int64_t y0, int64_t oh, int64_t j) {
    int64_t ow0, n;
    row_chunk(W, j, ow0, n);
    const int64_t it = oh * chunks + j;
    direct_chunk(X2, y0, s, wp, M, ep, oh, ow0, n, nullptr, y16, sums ? part.data() + it * M * 2 : nullptr);
  });
  if (!sums) return;
  parallel_for(0, M, 4, [&](int64_t m0, int64_t m1) {
    for (int64_t m = m0; m < m1; ++m) {
      double a = 0, b = 0;
      for (int64_t it = 0; it < items; ++it) {
        a += part[(it * M + m) * 2];
        b += part[(it * M + m) * 2 + 1];
      }
      sums[2 * m] += a;
      sums[2 * m + 1] += b;
    }
  });
}

void conv3x3_direct_bf16_runs(const float* x, const ConvShape& s, const std::vector<uint32_t>& wp, int64_t M,
                              const OutputStage& ep, const std::vector<int32_t>& pixels, float* y) {
  check_weights(s, wp, M);
  const int64_t C2 = (s.C + 1) / 2, H = s.H, W = s.W, nr = kNR;
  // Runs of consecutive pixels along a row, cut into chunks of at most kNR (the 8 x 48 tile past 32).
  std::vector<std::array<int64_t, 3>> chunks;  // row, first column, length
  for (size_t j = 0; j < pixels.size();) {
    const int64_t p = pixels[j], oh = p / W, ow = p % W;
    if (p < 0 || p >= H * W) fail("conv3x3_direct_bf16", "pixel ", p, " outside the ", H, "x", W, " map");
    int64_t len = 1;
    while (j + len < pixels.size() && pixels[j + len] == p + len && ow + len < W && len < nr) ++len;
    chunks.push_back({oh, ow, len});
    j += static_cast<size_t>(len);
  }
  if (chunks.empty()) return;
  TensorT<int32_t> buf = x2_buffer(H + 2, C2, W);
  uint32_t* X2 = reinterpret_cast<uint32_t*>(buf.data());
  std::vector<float> aff;
  pack_input(offset_source(x, s.C, ep, aff), s.C, H, W, 0, H + 2, X2);
  parallel_for(0, static_cast<int64_t>(chunks.size()), 4, [&](int64_t i0, int64_t i1) {
    for (int64_t i = i0; i < i1; ++i) {
      const auto& c = chunks[static_cast<size_t>(i)];
      direct_chunk(X2, 0, s, wp, M, ep, c[0], c[1], c[2], y);
    }
  });
}

#else

bool conv3x3_direct_bf16_supported(const ConvShape&) { return false; }
bool conv3x3_weight_grad_bf16_supported(const ConvShape&) { return false; }

void conv3x3_weight_grad_bf16(const float*, const float*, int64_t, const ConvShape&, int64_t, float*) {
  fail("conv3x3_weight_grad_bf16", "built without AVX512_BF16 (check conv3x3_weight_grad_bf16_supported first)");
}
void conv3x3_weight_grad_bf16(const Bf16Source&, const Bf16Source&, int64_t, const ConvShape&, int64_t, float*) {
  fail("conv3x3_weight_grad_bf16", "built without AVX512_BF16 (check conv3x3_weight_grad_bf16_supported first)");
}

void conv3x3_direct_bf16(const float*, const ConvShape&, const std::vector<uint32_t>&, int64_t, const float*, bool,
                         float*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}
void conv3x3_direct_bf16(const Bf16Source&, const ConvShape&, const std::vector<uint32_t>&, int64_t, const float*,
                         bool, float*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}
void conv3x3_direct_bf16_rows(const float*, const ConvShape&, const std::vector<uint32_t>&, int64_t,
                              const OutputStage&, int64_t, int64_t, float*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}
void conv3x3_direct_bf16_runs(const float*, const ConvShape&, const std::vector<uint32_t>&, int64_t,
                              const OutputStage&, const std::vector<int32_t>&, float*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}
void conv3x3_direct_bf16_stats(const Bf16Source&, const ConvShape&, const std::vector<uint32_t>&, int64_t,
                               const float*, bool, uint16_t*, double*) {
  fail("conv3x3_direct_bf16", "built without AVX512_BF16 (check conv3x3_direct_bf16_supported first)");
}

#endif

}  // namespace evn
