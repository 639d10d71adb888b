#include "core/winograd_c16.h"

#include <algorithm>
#include <cstring>

#include "core/error.h"
#include "core/parallel.h"
#include "core/gemm_packed_bf16.h"

#if defined(__AVX512BF16__)
#include "core/detail/bf16_tile.h"
#endif

namespace evn {

void nchw_to_c16(const float* x, int64_t C, int64_t H, int64_t W, float* x16) {
  EVN_CHECK(C % 16 == 0, "nchw_to_c16", "C = ", C, " is not a multiple of 16");
  const int64_t HW = H * W;
  parallel_for(0, C / 16, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b)
      for (int64_t p = 0; p < HW; ++p)
        for (int64_t l = 0; l < 16; ++l) x16[(b * HW + p) * 16 + l] = x[(b * 16 + l) * HW + p];
  });
}

void c16_to_nchw(const float* x16, int64_t C, int64_t H, int64_t W, float* x) {
  EVN_CHECK(C % 16 == 0, "c16_to_nchw", "C = ", C, " is not a multiple of 16");
  const int64_t HW = H * W;
  parallel_for(0, C / 16, 1, [&](int64_t b0, int64_t b1) {
    for (int64_t b = b0; b < b1; ++b)
      for (int64_t p = 0; p < HW; ++p)
        for (int64_t l = 0; l < 16; ++l) x[(b * 16 + l) * HW + p] = x16[(b * HW + p) * 16 + l];
  });
}

bool winograd_c16_available() {
#if defined(__AVX512BF16__)
  return true;
#else
  return false;
#endif
}

WinogradC16Weights winograd_c16_weights(const float* w, int64_t M, int64_t C, bool transpose_flip) {
  const int64_t Mo = transpose_flip ? C : M, Ci = transpose_flip ? M : C;
  EVN_CHECK(M > 0 && C > 0 && Mo % 16 == 0 && Ci % 16 == 0, "winograd_c16_weights",
            "the convolution's outputs (", Mo, ") and inputs (", Ci, ") must be positive multiples of 16");
  WinogradC16Weights u;
  u.M = Mo;
  u.C = Ci;
  const int64_t C2 = Ci / 2;
  u.words.assign(static_cast<size_t>(16 * C2 * Mo), 0);
  static const double G[4][3] = {{1, 0, 0}, {0.5, 0.5, 0.5}, {0.5, -0.5, 0.5}, {0, 0, 1}};
  parallel_for(0, Mo, 16, [&](int64_t m0, int64_t m1) {
    for (int64_t m = m0; m < m1; ++m)
      for (int64_t c = 0; c < Ci; ++c) {
        double g[3][3];
        for (int kh = 0; kh < 3; ++kh)
          for (int kw = 0; kw < 3; ++kw)
            g[kh][kw] = transpose_flip ? w[((c * C + m) * 3 + (2 - kh)) * 3 + (2 - kw)] : w[((m * C + c) * 3 + kh) * 3 + kw];
        for (int i = 0; i < 4; ++i)
          for (int j = 0; j < 4; ++j) {
            double s = 0;
            for (int a = 0; a < 3; ++a)
              for (int b = 0; b < 3; ++b) s += G[i][a] * g[a][b] * G[j][b];
            const uint32_t h = float_to_bf16(static_cast<float>(s));
            uint32_t& word = u.words[static_cast<size_t>(((4 * i + j) * C2 + c / 2) * Mo + m)];
            word |= (c % 2) ? h << 16 : h;
          }
      }
  });
  return u;
}

namespace {

// Tiles per register block of the GEMM: 6 tiles x 4 vectors of 16 outputs = 24 accumulators.
constexpr int kNT = 6;
// The NCHW form: tiles per chunk (a multiple of the register block and of 8, so a chunk's output
// columns are whole 16-pixel vectors) and output channels per pass over a chunk's V.
constexpr int64_t kNchwTiles = 24, kNchwM = 64;

int64_t chunk_tiles(int64_t C, int64_t M, int64_t TW) {
  // A chunk's transformed inputs (16 nt C bf16) and products (16 nt M fp32) within ~64 KiB, near L1
  // (48 KiB here): 6-12 tiles. 512 KiB (L2) ran 1.1-1.3x slower (BM_Conv3x3Bf16, 2026-12-25).
  const int64_t nt = std::max<int64_t>(kNT, (int64_t{64} << 10) / (16 * (2 * C + 4 * M)) / kNT * kNT);
  return std::min(nt, (TW + kNT - 1) / kNT * kNT);
}

template <class T>
std::vector<T>& scratch(size_t n) {
  thread_local std::vector<T> buf;
  if (buf.size() < n) buf.resize(n);  // a register block's padded tiles read earlier values; their results are dropped
  return buf;
}

#if defined(__AVX512BF16__)

// V = B^T d B of one tile's 4x4 patch (16 channels a vector), rounded to bf16: position xi = 4 i + j
// to dst[xi * stride] (both input transforms below).
inline void store_v(const __m512 d[4][4], uint16_t* dst, int64_t stride) {
  __m512 s[4][4];  // d B: columns combined
  for (int i = 0; i < 4; ++i) {
    s[i][0] = _mm512_sub_ps(d[i][0], d[i][2]);
    s[i][1] = _mm512_add_ps(d[i][1], d[i][2]);
    s[i][2] = _mm512_sub_ps(d[i][2], d[i][1]);
    s[i][3] = _mm512_sub_ps(d[i][1], d[i][3]);
  }
  for (int j = 0; j < 4; ++j) {  // B^T (d B): rows combined
    const __m512 v[4] = {_mm512_sub_ps(s[0][j], s[2][j]), _mm512_add_ps(s[1][j], s[2][j]),
                         _mm512_sub_ps(s[2][j], s[1][j]), _mm512_sub_ps(s[1][j], s[3][j])};
    for (int i = 0; i < 4; ++i)
      _mm256_storeu_si256(reinterpret_cast<__m256i*>(dst + (4 * i + j) * stride), (__m256i)_mm512_cvtneps_pbh(v[i]));
  }
}

// V = B^T d B for the tiles [tx0, tx0 + n) of tile row ty, every channel block, as bf16 into
// vb[(xi * nt + t) * C + c].
void input_transform(const float* x16, int64_t C, int64_t H, int64_t W, int64_t ty, int64_t tx0, int64_t n, int64_t nt,
                     uint16_t* vb) {
  const __m512 zero = _mm512_setzero_ps();
  for (int64_t cb = 0; cb < C / 16; ++cb) {
    const float* rows[4];
    for (int i = 0; i < 4; ++i) {
      const int64_t r = 2 * ty - 1 + i;
      rows[i] = (r >= 0 && r < H) ? x16 + (cb * H + r) * W * 16 : nullptr;
    }
    for (int64_t t = 0; t < n; ++t) {
      const int64_t c0 = 2 * (tx0 + t) - 1;
      __m512 d[4][4];
      const bool inside = c0 >= 0 && c0 + 3 < W;
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j)
          d[i][j] = rows[i] && (inside || (c0 + j >= 0 && c0 + j < W)) ? _mm512_loadu_ps(rows[i] + (c0 + j) * 16) : zero;
      store_v(d, vb + t * C + cb * 16, nt * C);
    }
  }
}

// out[t][m0 + 16 q + l] (row stride M) = sum over pairs k of the kNT tiles' V pairs times U's.
// ldo: out's row stride (M, or kNchwM for the NCHW form's passes of 64 channels).
template <int NV>
void tile_gemm(const uint32_t* v, int64_t C2, const uint32_t* uw, int64_t M, float* out, int64_t ldo) {
  __m512 acc[kNT][NV];
  for (int t = 0; t < kNT; ++t)
    for (int q = 0; q < NV; ++q) acc[t][q] = _mm512_setzero_ps();
  for (int64_t k = 0; k < C2; ++k) {
    __m512bh b[NV];
    for (int q = 0; q < NV; ++q) b[q] = (__m512bh)_mm512_loadu_si512(uw + k * M + 16 * q);
    for (int t = 0; t < kNT; ++t) {
      const __m512bh a = (__m512bh)_mm512_set1_epi32(static_cast<int>(v[t * C2 + k]));
      for (int q = 0; q < NV; ++q) acc[t][q] = _mm512_dpbf16_ps(acc[t][q], a, b[q]);
    }
  }
  for (int t = 0; t < kNT; ++t)
    for (int q = 0; q < NV; ++q) _mm512_storeu_ps(out + t * ldo + 16 * q, acc[t][q]);
}

// Y = A^T P A (+ bias, ReLU) for the tiles [tx0, tx0 + n) of tile row ty from the products
// pb[(xi * nt + t) * M + m], into y16.
void output_transform(const float* pb, int64_t M, int64_t H, int64_t W, int64_t ty, int64_t tx0, int64_t n, int64_t nt,
                      const float* bias, bool relu, float* y16) {
  for (int64_t mb = 0; mb < M / 16; ++mb) {
    const __m512 b = bias ? _mm512_loadu_ps(bias + 16 * mb) : _mm512_setzero_ps();
    for (int64_t t = 0; t < n; ++t) {
      __m512 p[4][4];
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) p[i][j] = _mm512_loadu_ps(pb + ((4 * i + j) * nt + t) * M + 16 * mb);
      __m512 s[2][4];  // A^T P: rows combined
      for (int j = 0; j < 4; ++j) {
        s[0][j] = _mm512_add_ps(_mm512_add_ps(p[0][j], p[1][j]), p[2][j]);
        s[1][j] = _mm512_sub_ps(_mm512_sub_ps(p[1][j], p[2][j]), p[3][j]);
      }
      const int64_t ox = 2 * (tx0 + t);
      for (int a = 0; a < 2; ++a) {
        const int64_t oy = 2 * ty + a;
        if (oy >= H) break;
        __m512 yv[2] = {_mm512_add_ps(_mm512_add_ps(_mm512_add_ps(s[a][0], s[a][1]), s[a][2]), b),
                        _mm512_add_ps(_mm512_sub_ps(_mm512_sub_ps(s[a][1], s[a][2]), s[a][3]), b)};
        for (int e = 0; e < 2 && ox + e < W; ++e) {
          if (relu) yv[e] = _mm512_max_ps(yv[e], _mm512_setzero_ps());
          _mm512_storeu_ps(y16 + ((mb * H + oy) * W + ox + e) * 16, yv[e]);
        }
      }
    }
  }
}

// The chunk's input patch rows 2ty-1 .. 2ty+2, columns 2tx0-1 .. 2tx0-1 + cols, from NCHW x into
// c16 form band[(cb * 4 + i) * cols_padded + col][16] (zero outside the image): one 16 x 16
// transpose per 16 channels x 16 pixels. off [C] (OutputStage::in_offset) or null: x - off
// instead, and -off outside the image.
void pack_band(const float* x, int64_t C, int64_t H, int64_t W, int64_t ty, int64_t tx0, int64_t cols, int64_t cp,
               const float* off, float* band) {
  const int64_t c0 = 2 * tx0 - 1;
  for (int64_t cb = 0; cb < C / 16; ++cb)
    for (int i = 0; i < 4; ++i) {
      const int64_t r = 2 * ty - 1 + i;
      float* dst = band + (cb * 4 + i) * cp * 16;
      if (r < 0 || r >= H) {
        if (!off) {
          std::memset(dst, 0, static_cast<size_t>(cols * 16) * sizeof(float));
          continue;
        }
        const __m512 e = _mm512_sub_ps(_mm512_setzero_ps(), _mm512_loadu_ps(off + cb * 16));
        for (int64_t q = 0; q < cols; ++q) _mm512_storeu_ps(dst + q * 16, e);
        continue;
      }
      for (int64_t g = 0; g < cols; g += 16) {
        // Columns c0 + g .. + 15 that lie in the image: [lo, hi) of this group.
        const int64_t lo = std::max<int64_t>(0, -(c0 + g)), hi = std::min<int64_t>(16, W - (c0 + g));
        const __mmask16 m = static_cast<__mmask16>(detail::mask_n(hi) & ~detail::mask_n(lo));
        __m512i v[16];
        for (int l = 0; l < 16; ++l) {
          __m512 a = _mm512_maskz_loadu_ps(m, x + ((cb * 16 + l) * H + r) * W + c0 + g);
          if (off) a = _mm512_sub_ps(a, _mm512_set1_ps(off[cb * 16 + l]));  // -off in the lanes outside
          v[l] = _mm512_castps_si512(a);
        }
        detail::transpose16(v);
        for (int64_t q = 0; q < 16 && g + q < cols; ++q) _mm512_storeu_si512(dst + (g + q) * 16, v[q]);
      }
    }
}

// V = B^T d B for the chunk's tiles from its c16 band, into vb[(xi * nt + t) * C + c] as bf16.
void band_transform(const float* band, int64_t C, int64_t cp, int64_t n, int64_t nt, uint16_t* vb) {
  for (int64_t cb = 0; cb < C / 16; ++cb)
    for (int64_t t = 0; t < n; ++t) {
      __m512 d[4][4];
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) d[i][j] = _mm512_loadu_ps(band + ((cb * 4 + i) * cp + 2 * t + j) * 16);
      store_v(d, vb + t * C + cb * 16, nt * C);
    }
}

// Output channels [m0, m0 + mn) of the chunk's tiles: Y = A^T P A from pb[(xi * nt + t) * kNchwM + m
// - m0], the output stage, then per 16 channels and 16 output pixels one transpose into NCHW rows
// (ep.pool2: each tile's max in the max-pool's order into row ty of y [M, H/2, W/2]).
void nchw_output(const float* pb, int64_t m0, int64_t mn, int64_t H, int64_t W, int64_t ty, int64_t tx0, int64_t n,
                 int64_t nt, const OutputStage& ep, float* y) {
  alignas(64) float stage[2][2 * kNchwTiles][16];  // [output row][column][channel lane]; pooled: [0][tile]
  for (int64_t mb = 0; mb < mn / 16; ++mb) {
    const int64_t mc = m0 + 16 * mb;
    const __m512 b = ep.bias ? _mm512_loadu_ps(ep.bias + mc) : _mm512_setzero_ps();
    const __m512 sc = ep.scale ? _mm512_loadu_ps(ep.scale + mc) : _mm512_set1_ps(1.f);
    const __m512 sh = ep.shift ? _mm512_loadu_ps(ep.shift + mc) : _mm512_setzero_ps();
    for (int64_t t = 0; t < n; ++t) {
      __m512 p[4][4];
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j) p[i][j] = _mm512_loadu_ps(pb + ((4 * i + j) * nt + t) * kNchwM + 16 * mb);
      __m512 s[2][4];
      for (int j = 0; j < 4; ++j) {
        s[0][j] = _mm512_add_ps(_mm512_add_ps(p[0][j], p[1][j]), p[2][j]);
        s[1][j] = _mm512_sub_ps(_mm512_sub_ps(p[1][j], p[2][j]), p[3][j]);
      }
      __m512 yv[2][2];
      for (int a = 0; a < 2; ++a) {
        yv[a][0] = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(s[a][0], s[a][1]), s[a][2]), b);
        yv[a][1] = _mm512_add_ps(_mm512_sub_ps(_mm512_sub_ps(s[a][1], s[a][2]), s[a][3]), b);
        for (int e = 0; e < 2; ++e) {
          if (ep.relu) yv[a][e] = _mm512_max_ps(yv[a][e], _mm512_setzero_ps());
          yv[a][e] = _mm512_fmadd_ps(yv[a][e], sc, sh);
          if (!ep.pool2) _mm512_store_ps(stage[a][2 * t + e], yv[a][e]);
        }
      }
      if (ep.pool2)
        _mm512_store_ps(stage[0][t], _mm512_max_ps(_mm512_max_ps(yv[0][0], yv[0][1]), _mm512_max_ps(yv[1][0], yv[1][1])));
    }
    if (ep.pool2) {  // pooled row ty, columns tx0 .. tx0 + n
      const int64_t h2 = H / 2, w2 = W / 2;
      for (int64_t g = 0; g < n; g += 16) {
        __m512i v[16];
        // Past the chunk's tiles: zeros, in lanes the masked stores drop (stage holds nothing there).
        for (int q = 0; q < 16; ++q) v[q] = g + q < n ? _mm512_load_si512(stage[0][g + q]) : _mm512_setzero_si512();
        detail::transpose16(v);
        const __mmask16 m = detail::mask_n(n - g);
        for (int l = 0; l < 16; ++l)
          _mm512_mask_storeu_ps(y + ((mc + l) * h2 + ty) * w2 + tx0 + g, m, _mm512_castsi512_ps(v[l]));
      }
      continue;
    }
    const int64_t ox0 = 2 * tx0;
    for (int a = 0; a < 2; ++a) {
      const int64_t oy = 2 * ty + a;
      if (oy >= H) break;
      for (int64_t g = 0; g < 2 * n; g += 16) {
        __m512i v[16];
        for (int q = 0; q < 16; ++q) v[q] = g + q < 2 * n ? _mm512_load_si512(stage[a][g + q]) : _mm512_setzero_si512();
        detail::transpose16(v);
        const __mmask16 m = detail::mask_n(std::min<int64_t>(2 * n - g, W - ox0 - g));
        for (int l = 0; l < 16; ++l)
          _mm512_mask_storeu_ps(y + ((mc + l) * H + oy) * W + ox0 + g, m, _mm512_castsi512_ps(v[l]));
      }
    }
  }
}

template <int NV>
void gemm_range(const uint16_t* vb, int64_t C, const WinogradC16Weights& u, int64_t m0, int64_t np, int64_t nt,
                int64_t ldp, float* pb) {
  const int64_t C2 = C / 2, M = u.M;
  for (int64_t xi = 0; xi < 16; ++xi) {
    const uint32_t* v = reinterpret_cast<const uint32_t*>(vb + xi * nt * C);
    const uint32_t* uw = u.words.data() + xi * C2 * M + m0;
    for (int64_t t0 = 0; t0 < np; t0 += kNT) tile_gemm<NV>(v + t0 * C2, C2, uw, M, pb + (xi * nt + t0) * ldp, ldp);
  }
}

#endif  // __AVX512BF16__

}  // namespace

void winograd_c16_conv3x3(const WinogradC16Weights& u, const float* x16, int64_t H, int64_t W, const float* bias,
                          bool relu, float* y16) {
  EVN_CHECK(H > 0 && W > 0, "winograd_c16_conv3x3", "image is ", H, "x", W);
  EVN_CHECK(u.M % 16 == 0 && u.C % 16 == 0 && static_cast<int64_t>(u.words.size()) == 8 * u.C * u.M,
            "winograd_c16_conv3x3", "weights of ", u.M, " x ", u.C, " with ", u.words.size(),
            " words: not from winograd_c16_weights");
#if defined(__AVX512BF16__)
  const int64_t C = u.C, M = u.M, C2 = C / 2, TW = (W + 1) / 2, TH = (H + 1) / 2;
  const int64_t nt = chunk_tiles(C, M, TW);
  parallel_for(0, TH, 1, [&](int64_t ty0, int64_t ty1) {
    uint16_t* vb = scratch<uint16_t>(static_cast<size_t>(16 * nt * C)).data();
    float* pb = scratch<float>(static_cast<size_t>(16 * nt * M)).data();
    for (int64_t ty = ty0; ty < ty1; ++ty)
      for (int64_t tx0 = 0; tx0 < TW; tx0 += nt) {
        const int64_t n = std::min(nt, TW - tx0), np = (n + kNT - 1) / kNT * kNT;
        input_transform(x16, C, H, W, ty, tx0, n, nt, vb);
        for (int64_t xi = 0; xi < 16; ++xi) {
          const uint32_t* v = reinterpret_cast<const uint32_t*>(vb + xi * nt * C);
          const uint32_t* uw = u.words.data() + xi * C2 * M;
          float* out = pb + xi * nt * M;
          for (int64_t t0 = 0; t0 < np; t0 += kNT)
            for (int64_t m0 = 0; m0 < M; m0 += 64) {
              const uint32_t* vt = v + t0 * C2;
              float* o = out + t0 * M + m0;
              switch (std::min<int64_t>(4, (M - m0) / 16)) {
                case 4: tile_gemm<4>(vt, C2, uw + m0, M, o, M); break;
                case 3: tile_gemm<3>(vt, C2, uw + m0, M, o, M); break;
                case 2: tile_gemm<2>(vt, C2, uw + m0, M, o, M); break;
                default: tile_gemm<1>(vt, C2, uw + m0, M, o, M); break;
              }
            }
        }
        output_transform(pb, M, H, W, ty, tx0, n, nt, bias, relu, y16);
      }
  });
#else
  (void)x16, (void)bias, (void)relu, (void)y16;
  fail("winograd_c16_conv3x3", "built without AVX512_BF16 (configure with -DEVN_NATIVE=ON on a CPU that has it)");
#endif
}

namespace {

// A run of n <= kNchwTiles consecutive tiles of tile row ty from column tile tx0.
struct Chunk {
  int64_t ty, tx0, n;
};

void check_nchw(const char* op, const WinogradC16Weights& u, int64_t H, int64_t W, const OutputStage& ep) {
  EVN_CHECK(H > 0 && W > 0, op, "image is ", H, "x", W);
  EVN_CHECK(u.M % 16 == 0 && u.C % 16 == 0 && static_cast<int64_t>(u.words.size()) == 8 * u.C * u.M, op, "weights of ",
            u.M, " x ", u.C, " with ", u.words.size(), " words: not from winograd_c16_weights");
  EVN_CHECK(!ep.pool2 || (H % 2 == 0 && W % 2 == 0), op, "the fused max-pool needs an even size, got ", H, "x", W);
}

void run_chunks(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep,
                const std::vector<Chunk>& chunks, float* y) {
#if defined(__AVX512BF16__)
  const int64_t C = u.C, M = u.M, nt = kNchwTiles;
  const int64_t cp = 2 * nt + 2 + 14;  // a chunk's 2 nt + 2 patch columns, packed in whole groups of 16
  parallel_for(0, static_cast<int64_t>(chunks.size()), 1, [&](int64_t k0, int64_t k1) {
    const int64_t band_floats = C / 16 * 4 * cp * 16;  // then the products: one buffer, grown once
    float* band = scratch<float>(static_cast<size_t>(band_floats + 16 * nt * kNchwM)).data();
    float* pb = band + band_floats;
    uint16_t* vb = scratch<uint16_t>(static_cast<size_t>(16 * nt * C)).data();
    for (int64_t k = k0; k < k1; ++k) {
      const Chunk& c = chunks[static_cast<size_t>(k)];
      const int64_t np = (c.n + kNT - 1) / kNT * kNT;
      pack_band(x, C, H, W, c.ty, c.tx0, 2 * c.n + 2, cp, ep.in_offset, band);
      band_transform(band, C, cp, c.n, nt, vb);
      for (int64_t m0 = 0; m0 < M; m0 += kNchwM) {
        const int64_t mn = std::min(kNchwM, M - m0);
        switch (mn / 16) {
          case 4: gemm_range<4>(vb, C, u, m0, np, nt, kNchwM, pb); break;
          case 3: gemm_range<3>(vb, C, u, m0, np, nt, kNchwM, pb); break;
          case 2: gemm_range<2>(vb, C, u, m0, np, nt, kNchwM, pb); break;
          default: gemm_range<1>(vb, C, u, m0, np, nt, kNchwM, pb); break;
        }
        nchw_output(pb, m0, mn, H, W, c.ty, c.tx0, c.n, nt, ep, y);
      }
    }
  });
#else
  (void)u, (void)x, (void)H, (void)W, (void)ep, (void)chunks, (void)y;
  fail("winograd_c16_conv3x3_nchw", "built without AVX512_BF16 (configure with -DEVN_NATIVE=ON on a CPU that has it)");
#endif
}

}  // namespace

void winograd_c16_conv3x3_nchw_rows(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W, int64_t ty0,
                                    int64_t ty1, const OutputStage& ep, float* y) {
  check_nchw("winograd_c16_conv3x3_nchw_rows", u, H, W, ep);
  const int64_t TH = (H + 1) / 2, TW = (W + 1) / 2;
  EVN_CHECK(ty0 >= 0 && ty0 <= ty1 && ty1 <= TH, "winograd_c16_conv3x3_nchw_rows", "tile rows [", ty0, ", ", ty1,
            ") outside [0, ", TH, "]");
  std::vector<Chunk> chunks;
  for (int64_t ty = ty0; ty < ty1; ++ty)
    for (int64_t tx0 = 0; tx0 < TW; tx0 += kNchwTiles) chunks.push_back({ty, tx0, std::min(kNchwTiles, TW - tx0)});
  run_chunks(u, x, H, W, ep, chunks, y);
}

void winograd_c16_conv3x3_nchw(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep,
                               float* y) {
  winograd_c16_conv3x3_nchw_rows(u, x, H, W, 0, (H + 1) / 2, ep, y);
}

void winograd_c16_conv3x3_nchw_tiles(const WinogradC16Weights& u, const float* x, int64_t H, int64_t W,
                                     const std::vector<int32_t>& tiles, const OutputStage& ep, float* y) {
  check_nchw("winograd_c16_conv3x3_nchw_tiles", u, H, W, ep);
  const int64_t TH = (H + 1) / 2, TW = (W + 1) / 2;
  std::vector<Chunk> chunks;
  for (size_t i = 0; i < tiles.size(); ++i) {
    const int64_t t = tiles[i];
    EVN_CHECK(t >= 0 && t < TH * TW && (i == 0 || t > tiles[i - 1]), "winograd_c16_conv3x3_nchw_tiles", "tile ", t,
              " at ", i, ": tiles must be ascending in [0, ", TH * TW, ")");
    const int64_t ty = t / TW, tx = t % TW;
    Chunk* last = chunks.empty() ? nullptr : &chunks.back();
    if (last && last->ty == ty && last->tx0 + last->n == tx && last->n < kNchwTiles) ++last->n;
    else chunks.push_back({ty, tx, 1});
  }
  run_chunks(u, x, H, W, ep, chunks, y);
}

}  // namespace evn
