#include "core/winograd.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "core/gemm_packed.h"
#include "core/parallel.h"

#if defined(__AVX512F__)
#include <immintrin.h>
#endif

namespace evn {

WinogradWeights winograd_weights(const float* w, int64_t M, int64_t C) {
  if (M <= 0 || C <= 0) fail("winograd_weights", "M = ", M, " and C = ", C, " must be positive");
  static const double G[4][3] = {{1, 0, 0}, {0.5, 0.5, 0.5}, {0.5, -0.5, 0.5}, {0, 0, 1}};
  WinogradWeights u;
  u.M = M;
  u.C = C;
  u.plain.resize(static_cast<size_t>(16 * M * C));
  for (int64_t m = 0; m < M; ++m)
    for (int64_t c = 0; c < C; ++c) {
      const float* g = w + (m * C + c) * 9;
      double gg[4][3];  // G g
      for (int i = 0; i < 4; ++i)
        for (int b = 0; b < 3; ++b) gg[i][b] = G[i][0] * g[b] + G[i][1] * g[3 + b] + G[i][2] * g[6 + b];
      for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j)
          u.plain[static_cast<size_t>(((4 * i + j) * M + m) * C + c)] =
              static_cast<float>(gg[i][0] * G[j][0] + gg[i][1] * G[j][1] + gg[i][2] * G[j][2]);
    }
  const size_t panel = packed_a_floats(M, C);
  u.packed.resize(16 * panel);
  for (int xi = 0; xi < 16; ++xi) pack_a(Trans::kNo, M, C, u.plain.data() + xi * M * C, C, u.packed.data() + xi * panel);
  return u;
}

namespace {

void check_args(const char* who, const WinogradWeights& u, int64_t H, int64_t W, const OutputStage& ep) {
  if (u.M <= 0 || u.C <= 0 || u.plain.size() != static_cast<size_t>(16 * u.M * u.C))
    fail(who, "weights not prepared (M = ", u.M, ", C = ", u.C, "): use winograd_weights()");
  if (H <= 0 || W <= 0) fail(who, "image ", H, "x", W, " must be non-empty");
  if (ep.pool2 && (H % 2 || W % 2)) fail(who, "the fused 2x2 max-pool needs an even image, got ", H, "x", W);
}

// The max-pool's order (nn's maxpool, std::max keeping the first of equals).
inline float pool4(float y00, float y01, float y10, float y11) { return std::max(std::max(y00, y01), std::max(y10, y11)); }

// The epilogue on one value, in the kernel's operation order.
inline float finish(float s, int64_t m, const OutputStage& ep) {
  float v = s + (ep.bias ? ep.bias[m] : 0.f);
  if (ep.relu) v = std::max(v, 0.f);
  if (ep.scale || ep.shift) v = std::fma(ep.scale ? ep.scale[m] : 1.f, v, ep.shift ? ep.shift[m] : 0.f);
  return v;
}

void check_tiles(const std::vector<int32_t>& tiles, int64_t H, int64_t W) {
  const int64_t T = ((H + 1) / 2) * ((W + 1) / 2);
  for (size_t i = 0; i < tiles.size(); ++i)
    if (tiles[i] < 0 || tiles[i] >= T || (i > 0 && tiles[i] <= tiles[i - 1]))
      fail("winograd_conv3x3_tiles", "tile list entry ", i, " = ", tiles[i], ": expected ascending tiles in [0, ", T,
           ") for a ", H, "x", W, " image");
}

void check_rows(int64_t ty0, int64_t ty1, int64_t H) {
  if (ty0 < 0 || ty1 < ty0 || ty1 > (H + 1) / 2)
    fail("winograd_conv3x3_rows", "tile rows [", ty0, ", ", ty1, ") outside [0, ", (H + 1) / 2, ") for ", H, " rows");
}

}  // namespace

void winograd_conv3x3_reference(const WinogradWeights& u, const float* x, int64_t H, int64_t W,
                                const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3_reference", u, H, W, ep);
  const int64_t M = u.M, C = u.C, TH = (H + 1) / 2, TW = (W + 1) / 2;
  std::vector<float> V(static_cast<size_t>(16 * C));
  for (int64_t ty = 0; ty < TH; ++ty)
    for (int64_t tx = 0; tx < TW; ++tx) {
      for (int64_t c = 0; c < C; ++c) {
        float d[4][4], t[4][4];
        for (int r = 0; r < 4; ++r)
          for (int k = 0; k < 4; ++k) {
            const int64_t iy = 2 * ty - 1 + r, ix = 2 * tx - 1 + k;
            d[r][k] = iy >= 0 && iy < H && ix >= 0 && ix < W ? x[(c * H + iy) * W + ix] : 0.f;
          }
        for (int r = 0; r < 4; ++r) {  // d B (along each row), then B^T (down the columns)
          t[r][0] = d[r][0] - d[r][2];
          t[r][1] = d[r][1] + d[r][2];
          t[r][2] = d[r][2] - d[r][1];
          t[r][3] = d[r][1] - d[r][3];
        }
        for (int j = 0; j < 4; ++j) {
          V[static_cast<size_t>((0 + j) * C + c)] = t[0][j] - t[2][j];
          V[static_cast<size_t>((4 + j) * C + c)] = t[1][j] + t[2][j];
          V[static_cast<size_t>((8 + j) * C + c)] = t[2][j] - t[1][j];
          V[static_cast<size_t>((12 + j) * C + c)] = t[1][j] - t[3][j];
        }
      }
      for (int64_t m = 0; m < M; ++m) {
        float q[4][4], s[4][2];
        for (int xi = 0; xi < 16; ++xi) {
          const float* uw = u.plain.data() + (xi * M + m) * C;
          float acc = 0.f;
          for (int64_t c = 0; c < C; ++c) acc = std::fma(uw[c], V[static_cast<size_t>(xi * C + c)], acc);
          q[xi / 4][xi % 4] = acc + 0.f;  // the GEMM's store adds a zero bias
        }
        for (int i = 0; i < 4; ++i) {  // M A (along each row), then A^T (down the columns)
          s[i][0] = q[i][0] + q[i][1] + q[i][2];
          s[i][1] = q[i][1] - q[i][2] - q[i][3];
        }
        float o[2][2];  // [a][b]: output (2 ty + a, 2 tx + b)
        for (int b = 0; b < 2; ++b) {
          o[0][b] = finish(s[0][b] + s[1][b] + s[2][b], m, ep);
          o[1][b] = finish(s[1][b] - s[2][b] - s[3][b], m, ep);
        }
        if (ep.pool2) {
          y[(m * TH + ty) * TW + tx] = pool4(o[0][0], o[0][1], o[1][0], o[1][1]);
          continue;
        }
        for (int a = 0; a < 2; ++a)
          for (int b = 0; b < 2; ++b) {
            const int64_t oy = 2 * ty + a, ox = 2 * tx + b;
            if (oy < H && ox < W) y[(m * H + oy) * W + ox] = o[a][b];
          }
      }
    }
}

#if defined(__AVX512F__)

bool winograd_available() { return true; }

namespace {

// Lanes i of p[start + i] that lie in [0, W).
inline __mmask16 row_mask(int64_t start, int64_t W) {
  const int64_t lo = std::clamp<int64_t>(-start, 0, 16), hi = std::clamp<int64_t>(W - start, 0, 16);
  if (hi <= lo) return 0;
  return static_cast<__mmask16>(((1u << hi) - 1u) & ~((1u << lo) - 1u));
}

inline __mmask16 lanes(int64_t n) { return static_cast<__mmask16>(n >= 16 ? 0xFFFFu : (1u << n) - 1u); }

// Tiles of a chunk, as runs of at most 16 consecutive tiles of one tile row: f(ty, tx, chunk
// column, count). The chunk is tiles [t0, t0 + n) of the image, or the n entries at list.
template <class F>
void for_each_group(const int32_t* list, int64_t t0, int64_t n, int64_t TW, F&& f) {
  for (int64_t q = 0; q < n;) {
    const int64_t t = list ? list[q] : t0 + q, ty = t / TW, tx = t % TW;
    int64_t len = 1;
    if (list) {
      while (q + len < n && len < 16 && tx + len < TW && list[q + len] == t + len) ++len;
    } else {
      len = std::min<int64_t>({16, TW - tx, n - q});
    }
    f(ty, tx, q, len);
    q += len;
  }
}

// V = B^T d B of the tiles [t0, t0 + n) into 16 packed B matrices (C x chunk columns, 48-column panels).
void input_transform(const float* x, int64_t C, int64_t H, int64_t W, int64_t TW, const int32_t* list, int64_t t0,
                     int64_t n, float* vp, int64_t vstride) {
  const __m512i even = _mm512_set_epi32(30, 28, 26, 24, 22, 20, 18, 16, 14, 12, 10, 8, 6, 4, 2, 0);
  const __m512i odd = _mm512_set_epi32(31, 29, 27, 25, 23, 21, 19, 17, 15, 13, 11, 9, 7, 5, 3, 1);
  for_each_group(list, t0, n, TW, [&](int64_t ty, int64_t tx, int64_t j, int64_t L) {
    const int64_t c0 = 2 * tx - 1;  // the patch's first input column
    const __mmask16 m0 = row_mask(c0, W), m1 = row_mask(c0 + 16, W), m2 = row_mask(c0 + 2, W), m3 = row_mask(c0 + 18, W);
    const int64_t p = j / kPackNR, o = j % kPackNR, first = std::min<int64_t>(L, kPackNR - o);
    const __mmask16 keep0 = lanes(first), keep1 = static_cast<__mmask16>(lanes(L) & ~keep0);
    for (int64_t c = 0; c < C; ++c) {
      __m512 t[4][4];
      for (int r = 0; r < 4; ++r) {
        const int64_t iy = 2 * ty - 1 + r;
        __m512 d0, d1, d2, d3;
        if (iy < 0 || iy >= H) {
          d0 = d1 = d2 = d3 = _mm512_setzero_ps();
        } else {
          const float* row = x + (c * H + iy) * W + c0;
          const __m512 lo = _mm512_maskz_loadu_ps(m0, row), hi = _mm512_maskz_loadu_ps(m1, row + 16);
          const __m512 lo2 = _mm512_maskz_loadu_ps(m2, row + 2), hi2 = _mm512_maskz_loadu_ps(m3, row + 18);
          d0 = _mm512_permutex2var_ps(lo, even, hi);   // columns 2 tx - 1
          d1 = _mm512_permutex2var_ps(lo, odd, hi);    // 2 tx
          d2 = _mm512_permutex2var_ps(lo2, even, hi2); // 2 tx + 1
          d3 = _mm512_permutex2var_ps(lo2, odd, hi2);  // 2 tx + 2
        }
        t[r][0] = _mm512_sub_ps(d0, d2);
        t[r][1] = _mm512_add_ps(d1, d2);
        t[r][2] = _mm512_sub_ps(d2, d1);
        t[r][3] = _mm512_sub_ps(d1, d3);
      }
      for (int k = 0; k < 4; ++k) {
        const __m512 v[4] = {_mm512_sub_ps(t[0][k], t[2][k]), _mm512_add_ps(t[1][k], t[2][k]),
                             _mm512_sub_ps(t[2][k], t[1][k]), _mm512_sub_ps(t[1][k], t[3][k])};
        for (int i = 0; i < 4; ++i) {
          float* base = vp + (4 * i + k) * vstride + c * kPackNR;
          _mm512_mask_storeu_ps(base + p * kPackNR * C + o, keep0, v[i]);
          // Lanes past the panel's end go to the next panel's start (masked: no access before it).
          if (keep1) _mm512_mask_storeu_ps(base + (p + 1) * kPackNR * C - first, keep1, v[i]);
        }
      }
    }
  });
}

// Y = A^T q A of the chunk's GEMM results q [16][M][ldq], the epilogue, and the stores.
void output_transform(const float* q, int64_t M, int64_t ldq, int64_t H, int64_t W, int64_t TW, const int32_t* list,
                      int64_t t0, int64_t n, const OutputStage& ep, float* y) {
  const __m512i lo_idx = _mm512_set_epi32(23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  const __m512i hi_idx = _mm512_set_epi32(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8);
  const int64_t qs = M * ldq;
  for_each_group(list, t0, n, TW, [&](int64_t ty, int64_t tx, int64_t j, int64_t L) {
    const __mmask16 in = lanes(L);
    const int64_t ox = 2 * tx;
    const __mmask16 s0 = row_mask(ox, W) & lanes(2 * L), s1 = row_mask(ox + 16, W) & lanes(2 * L - 16 > 0 ? 2 * L - 16 : 0);
    for (int64_t m = 0; m < M; ++m) {
      const float* qm = q + m * ldq + j;
      __m512 s[4][2];
      for (int i = 0; i < 4; ++i) {
        const __m512 a = _mm512_maskz_loadu_ps(in, qm + (4 * i + 0) * qs), b = _mm512_maskz_loadu_ps(in, qm + (4 * i + 1) * qs);
        const __m512 c = _mm512_maskz_loadu_ps(in, qm + (4 * i + 2) * qs), d = _mm512_maskz_loadu_ps(in, qm + (4 * i + 3) * qs);
        s[i][0] = _mm512_add_ps(_mm512_add_ps(a, b), c);
        s[i][1] = _mm512_sub_ps(_mm512_sub_ps(b, c), d);
      }
      const __m512 bias = _mm512_set1_ps(ep.bias ? ep.bias[m] : 0.f);
      const __m512 scale = _mm512_set1_ps(ep.scale ? ep.scale[m] : 1.f), shift = _mm512_set1_ps(ep.shift ? ep.shift[m] : 0.f);
      __m512 pooled = _mm512_setzero_ps();
      for (int a = 0; a < 2; ++a) {
        const int64_t oy = 2 * ty + a;
        if (oy >= H) break;
        __m512 v[2];
        for (int b = 0; b < 2; ++b) {
          __m512 o = a == 0 ? _mm512_add_ps(_mm512_add_ps(s[0][b], s[1][b]), s[2][b])
                            : _mm512_sub_ps(_mm512_sub_ps(s[1][b], s[2][b]), s[3][b]);
          o = _mm512_add_ps(o, bias);
          if (ep.relu) o = _mm512_max_ps(o, _mm512_setzero_ps());
          if (ep.scale || ep.shift) o = _mm512_fmadd_ps(scale, o, shift);
          v[b] = o;
        }
        if (ep.pool2) {
          // std::max(p, q) is VMAXPS(q, p): the second operand on equals (and NaN), as pool4.
          const __m512 row_max = _mm512_max_ps(v[1], v[0]);
          pooled = a == 0 ? row_max : _mm512_max_ps(row_max, pooled);
          continue;
        }
        float* row = y + (m * H + oy) * W + ox;
        _mm512_mask_storeu_ps(row, s0, _mm512_permutex2var_ps(v[0], lo_idx, v[1]));
        if (s1) _mm512_mask_storeu_ps(row + 16, s1, _mm512_permutex2var_ps(v[0], hi_idx, v[1]));
      }
      if (ep.pool2) _mm512_mask_storeu_ps(y + (m * (H / 2) + ty) * (W / 2) + tx, in, pooled);
    }
  });
}

template <int kSlot>
std::vector<float>& scratch(size_t n) {
  thread_local std::vector<float> buf;
  if (buf.size() < n) buf.resize(n);  // zero-filled once: panel tails never hold garbage
  return buf;
}

// Chunks of the tiles (the T tiles from `first`, or the T entries of list), parallel; a chunk's
// results do not depend on the split.
void run(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const int32_t* list, int64_t first, int64_t T,
         const OutputStage& ep, float* y) {
  const int64_t M = u.M, C = u.C, TW = (W + 1) / 2;
  // Tiles per chunk: the 16 transformed inputs and 16 GEMM results of a chunk within ~1 MiB (L2),
  // in whole 48-column panels.
  const int64_t nt = std::clamp<int64_t>((1 << 20) / (64 * (C + M)) / kPackNR * kPackNR, kPackNR, 4 * kPackNR);
  const int64_t chunks = (T + nt - 1) / nt;
  const size_t apanel = packed_a_floats(M, C), vstride = packed_b_floats(C, nt);
  parallel_for(0, chunks, 1, [&](int64_t k0, int64_t k1) {
    auto& vp = scratch<0>(16 * vstride);
    auto& q = scratch<1>(static_cast<size_t>(16 * M * nt));
    for (int64_t k = k0; k < k1; ++k) {
      const int64_t q0 = k * nt, n = std::min(nt, T - q0), t0 = first + q0;
      const int32_t* l = list ? list + q0 : nullptr;
      input_transform(x, C, H, W, TW, l, t0, n, vp.data(), static_cast<int64_t>(vstride));
      for (int xi = 0; xi < 16; ++xi)
        gemm_packed(M, n, C, u.packed.data() + xi * apanel, vp.data() + xi * vstride, q.data() + xi * M * nt, nt, nullptr,
                    false, false);
      output_transform(q.data(), M, nt, H, W, TW, l, t0, n, ep, y);
    }
  });
}

}  // namespace

void winograd_conv3x3(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3", u, H, W, ep);
  run(u, x, H, W, nullptr, 0, ((H + 1) / 2) * ((W + 1) / 2), ep, y);
}

void winograd_conv3x3_rows(const WinogradWeights& u, const float* x, int64_t H, int64_t W, int64_t ty0, int64_t ty1,
                           const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3_rows", u, H, W, ep);
  check_rows(ty0, ty1, H);
  const int64_t TW = (W + 1) / 2;
  if (ty1 > ty0) run(u, x, H, W, nullptr, ty0 * TW, (ty1 - ty0) * TW, ep, y);
}

void winograd_conv3x3_tiles(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const std::vector<int32_t>& tiles,
                            const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3_tiles", u, H, W, ep);
  check_tiles(tiles, H, W);
  if (!tiles.empty()) run(u, x, H, W, tiles.data(), 0, static_cast<int64_t>(tiles.size()), ep, y);
}

#else

bool winograd_available() { return false; }

void winograd_conv3x3(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const OutputStage& ep, float* y) {
  winograd_conv3x3_reference(u, x, H, W, ep, y);
}

void winograd_conv3x3_rows(const WinogradWeights& u, const float* x, int64_t H, int64_t W, int64_t ty0, int64_t ty1,
                           const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3_rows", u, H, W, ep);
  check_rows(ty0, ty1, H);
  std::vector<int32_t> tiles;
  for (int64_t t = ty0 * ((W + 1) / 2); t < ty1 * ((W + 1) / 2); ++t) tiles.push_back(static_cast<int32_t>(t));
  winograd_conv3x3_tiles(u, x, H, W, tiles, ep, y);
}

void winograd_conv3x3_tiles(const WinogradWeights& u, const float* x, int64_t H, int64_t W, const std::vector<int32_t>& tiles,
                            const OutputStage& ep, float* y) {
  check_args("winograd_conv3x3_tiles", u, H, W, ep);
  check_tiles(tiles, H, W);
  std::vector<float> full(static_cast<size_t>(u.M * H * W));
  winograd_conv3x3_reference(u, x, H, W, ep, full.data());
  const int64_t TW = (W + 1) / 2;
  if (ep.pool2) {  // full is [M, H/2, W/2], one value per tile
    for (int32_t t : tiles)
      for (int64_t m = 0; m < u.M; ++m) y[m * (H / 2) * TW + t] = full[static_cast<size_t>(m * (H / 2) * TW + t)];
    return;
  }
  for (int32_t t : tiles)
    for (int64_t m = 0; m < u.M; ++m)
      for (int a = 0; a < 2; ++a)
        for (int b = 0; b < 2; ++b) {
          const int64_t oy = 2 * (t / TW) + a, ox = 2 * (t % TW) + b;
          if (oy < H && ox < W) y[(m * H + oy) * W + ox] = full[static_cast<size_t>((m * H + oy) * W + ox)];
        }
}

#endif

}  // namespace evn
