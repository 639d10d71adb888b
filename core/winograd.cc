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

namespace {

// U = G g G^T for every (m, c) with an n x 3 G (n = 4: F(2x2), n = 6: F(4x4)), in double and rounded
// once, into plain [n * n][M][C], and packed as n * n consecutive A panels for the GEMM.
template <int n>
void transform_weights(const double (&G)[n][3], const float* w, int64_t M, int64_t C, const char* who,
                       std::vector<float>& plain, std::vector<float>& packed) {
  if (M <= 0 || C <= 0) fail(who, "M = ", M, " and C = ", C, " must be positive");
  plain.resize(static_cast<size_t>(n * n * M * C));
  for (int64_t m = 0; m < M; ++m)
    for (int64_t c = 0; c < C; ++c) {
      const float* g = w + (m * C + c) * 9;
      double gg[n][3];  // G g
      for (int i = 0; i < n; ++i)
        for (int b = 0; b < 3; ++b) gg[i][b] = G[i][0] * g[b] + G[i][1] * g[3 + b] + G[i][2] * g[6 + b];
      for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j)
          plain[static_cast<size_t>(((n * i + j) * M + m) * C + c)] =
              static_cast<float>(gg[i][0] * G[j][0] + gg[i][1] * G[j][1] + gg[i][2] * G[j][2]);
    }
  const size_t panel = packed_a_floats(M, C);
  packed.resize(n * n * panel);
  for (int xi = 0; xi < n * n; ++xi) pack_a(Trans::kNo, M, C, plain.data() + xi * M * C, C, packed.data() + xi * panel);
}

}  // namespace

WinogradWeights winograd_weights(const float* w, int64_t M, int64_t C) {
  static const double G[4][3] = {{1, 0, 0}, {0.5, 0.5, 0.5}, {0.5, -0.5, 0.5}, {0, 0, 1}};
  WinogradWeights u;
  transform_weights(G, w, M, C, "winograd_weights", u.plain, u.packed);
  u.M = M;
  u.C = C;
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

Winograd4Weights winograd4_weights(const float* w, int64_t M, int64_t C) {
  static const double G[6][3] = {{0.25, 0, 0},           {-1.0 / 6, -1.0 / 6, -1.0 / 6}, {-1.0 / 6, 1.0 / 6, -1.0 / 6},
                                 {1.0 / 24, 1.0 / 12, 1.0 / 6}, {1.0 / 24, -1.0 / 12, 1.0 / 6}, {0, 0, 1}};
  Winograd4Weights u;
  transform_weights(G, w, M, C, "winograd4_weights", u.plain, u.packed);
  u.M = M;
  u.C = C;
  return u;
}

namespace {

// F(4x4, 3x3)'s 1-D transforms, written once for the scalar statement (float) and the kernel
// (__m512), so both round the same operations in the same order. Every product by a constant
// that is not a power of two sits inside an fma; products by powers of two are exact, so no
// compiler contraction can change a bit.
struct ScalarOps {
  static float add(float a, float b) { return a + b; }
  static float sub(float a, float b) { return a - b; }
  static float fma(float k, float a, float b) { return std::fma(k, a, b); }
};

// v = B^T d: rows 4d0 - 5d2 + d4 | -4(d1 + d2) + d3 + d4 | 4(d1 - d2) + d4 - d3 |
// +-2(d3 - d1) + d4 - d2 | 4d1 - 5d3 + d5.
template <class O, class T>
inline void input6(const T d[6], T v[6]) {
  v[0] = O::fma(-5.f, d[2], O::fma(4.f, d[0], d[4]));
  v[1] = O::fma(-4.f, O::add(d[1], d[2]), O::add(d[3], d[4]));
  v[2] = O::fma(4.f, O::sub(d[1], d[2]), O::sub(d[4], d[3]));
  const T e = O::sub(d[3], d[1]), f = O::sub(d[4], d[2]);
  v[3] = O::fma(2.f, e, f);
  v[4] = O::fma(-2.f, e, f);
  v[5] = O::fma(-5.f, d[3], O::fma(4.f, d[1], d[5]));
}

// o = A^T q: rows q0 + q1 + q2 + q3 + q4 | q1 - q2 + 2(q3 - q4) | q1 + q2 + 4(q3 + q4) | q1 - q2 + 8(q3 - q4) + q5.
template <class O, class T>
inline void output6(const T q[6], T o[4]) {
  const T a = O::add(q[1], q[2]), b = O::sub(q[1], q[2]), c = O::add(q[3], q[4]), d = O::sub(q[3], q[4]);
  o[0] = O::add(O::add(q[0], a), c);
  o[1] = O::fma(2.f, d, b);
  o[2] = O::fma(4.f, c, a);
  o[3] = O::add(O::fma(8.f, d, b), q[5]);
}

void check_args4(const char* who, const Winograd4Weights& u, int64_t H, int64_t W, int64_t r0, int64_t r1, const OutputStage& ep) {
  if (u.M <= 0 || u.C <= 0 || u.plain.size() != static_cast<size_t>(36 * u.M * u.C))
    fail(who, "weights not prepared (M = ", u.M, ", C = ", u.C, "): use winograd4_weights()");
  if (H <= 0 || W <= 0) fail(who, "image ", H, "x", W, " must be non-empty");
  if (r0 < 0 || r1 < r0 || r1 > H) fail(who, "rows [", r0, ", ", r1, ") outside [0, ", H, "]");
  if (ep.pool2 && (H % 2 || W % 2 || r0 % 2 || r1 % 2))
    fail(who, "the fused 2x2 max-pool needs an even image and even rows, got ", H, "x", W, ", rows [", r0, ", ", r1, ")");
}

}  // namespace

void winograd4_conv3x3_rows_reference(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0,
                                      int64_t r1, const OutputStage& ep, float* y) {
  check_args4("winograd4_conv3x3_rows_reference", u, H, W, r0, r1, ep);
  const int64_t M = u.M, C = u.C, TR = (r1 - r0 + 3) / 4, TW = (W + 3) / 4;
  std::vector<float> V(static_cast<size_t>(36 * C));
  for (int64_t ty = 0; ty < TR; ++ty)
    for (int64_t tx = 0; tx < TW; ++tx) {
      for (int64_t c = 0; c < C; ++c) {
        float t[6][6];
        for (int r = 0; r < 6; ++r) {  // d B along each input row, then B^T down the columns
          float d[6];
          const int64_t iy = r0 + 4 * ty - 1 + r;
          for (int k = 0; k < 6; ++k) {
            const int64_t ix = 4 * tx - 1 + k;
            d[k] = iy >= 0 && iy < H && ix >= 0 && ix < W ? x[(c * H + iy) * W + ix] : 0.f;
          }
          input6<ScalarOps>(d, t[r]);
        }
        for (int k = 0; k < 6; ++k) {
          float col[6], v[6];
          for (int r = 0; r < 6; ++r) col[r] = t[r][k];
          input6<ScalarOps>(col, v);
          for (int i = 0; i < 6; ++i) V[static_cast<size_t>((6 * i + k) * C + c)] = v[i];
        }
      }
      for (int64_t m = 0; m < M; ++m) {
        float s[6][4];
        for (int i = 0; i < 6; ++i) {  // q A along each row of q, then A^T down the columns
          float q[6];
          for (int j = 0; j < 6; ++j) {
            const float* uw = u.plain.data() + ((6 * i + j) * M + m) * C;
            float acc = 0.f;
            for (int64_t c = 0; c < C; ++c) acc = std::fma(uw[c], V[static_cast<size_t>((6 * i + j) * C + c)], acc);
            q[j] = acc + 0.f;  // the GEMM's store adds a zero bias
          }
          output6<ScalarOps>(q, s[i]);
        }
        float o[4][4];  // [a][b]: output (r0 + 4 ty + a, 4 tx + b)
        for (int b = 0; b < 4; ++b) {
          float col[6], ob[4];
          for (int i = 0; i < 6; ++i) col[i] = s[i][b];
          output6<ScalarOps>(col, ob);
          for (int a = 0; a < 4; ++a) o[a][b] = finish(ob[a], m, ep);
        }
        for (int a = 0; a < 4; ++a)
          for (int b = 0; b < 4; ++b) {
            const int64_t oy = r0 + 4 * ty + a, ox = 4 * tx + b;
            if (oy >= r1 || ox >= W) continue;
            if (!ep.pool2) y[(m * H + oy) * W + ox] = o[a][b];
            else if (a % 2 == 0 && b % 2 == 0)
              y[(m * (H / 2) + oy / 2) * (W / 2) + ox / 2] = pool4(o[a][b], o[a][b + 1], o[a + 1][b], o[a + 1][b + 1]);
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

struct VecOps {
  static __m512 add(__m512 a, __m512 b) { return _mm512_add_ps(a, b); }
  static __m512 sub(__m512 a, __m512 b) { return _mm512_sub_ps(a, b); }
  static __m512 fma(float k, __m512 a, __m512 b) { return _mm512_fmadd_ps(_mm512_set1_ps(k), a, b); }
};

// Lanes 0-7: elements k, k + 4, ..., k + 28 of the 32 floats (a, b); lanes 8-15 the same again.
inline __m512i stride4(int k) {
  alignas(64) int32_t idx[16];
  for (int i = 0; i < 16; ++i) idx[i] = k + 4 * (i % 8);
  return _mm512_load_si512(idx);
}

// Lane i = element k + 4 i of the 64 floats X[0..3] (sel = stride4(k)).
inline __m512 deinterleave4(const __m512 X[4], __m512i sel) {
  return _mm512_shuffle_f32x4(_mm512_permutex2var_ps(X[0], sel, X[1]), _mm512_permutex2var_ps(X[2], sel, X[3]), 0x44);
}

// V = B^T d B of the chunk's tiles [t0, t0 + n) (rows anchored at r0) into 36 packed B matrices.
void input_transform4(const float* x, int64_t C, int64_t H, int64_t W, int64_t r0, int64_t TW, int64_t t0, int64_t n,
                      float* vp, int64_t vstride) {
  const __m512i sel[4] = {stride4(0), stride4(1), stride4(2), stride4(3)};
  for_each_group(nullptr, t0, n, TW, [&](int64_t ty, int64_t tx, int64_t j, int64_t L) {
    const int64_t c0 = 4 * tx - 1;  // the patch's first input column; lane i's patch starts at c0 + 4 i
    __mmask16 ma[4], mb[4];
    for (int q = 0; q < 4; ++q) ma[q] = row_mask(c0 + 16 * q, W), mb[q] = row_mask(c0 + 4 + 16 * q, W);
    const int64_t p = j / kPackNR, o = j % kPackNR, first = std::min<int64_t>(L, kPackNR - o);
    const __mmask16 keep0 = lanes(first), keep1 = static_cast<__mmask16>(lanes(L) & ~keep0);
    for (int64_t c = 0; c < C; ++c) {
      __m512 t[6][6];
      for (int r = 0; r < 6; ++r) {
        const int64_t iy = r0 + 4 * ty - 1 + r;
        __m512 d[6];
        if (iy < 0 || iy >= H) {
          for (auto& v : d) v = _mm512_setzero_ps();
        } else {
          const float* row = x + (c * H + iy) * W + c0;
          __m512 A[4], B[4];
          for (int q = 0; q < 4; ++q) {
            A[q] = _mm512_maskz_loadu_ps(ma[q], row + 16 * q);
            B[q] = _mm512_maskz_loadu_ps(mb[q], row + 4 + 16 * q);
          }
          for (int k = 0; k < 4; ++k) d[k] = deinterleave4(A, sel[k]);
          d[4] = deinterleave4(B, sel[0]);
          d[5] = deinterleave4(B, sel[1]);
        }
        input6<VecOps>(d, t[r]);
      }
      for (int k = 0; k < 6; ++k) {
        const __m512 col[6] = {t[0][k], t[1][k], t[2][k], t[3][k], t[4][k], t[5][k]};
        __m512 v[6];
        input6<VecOps>(col, v);
        for (int i = 0; i < 6; ++i) {
          float* base = vp + (6 * i + k) * vstride + c * kPackNR;
          _mm512_mask_storeu_ps(base + p * kPackNR * C + o, keep0, v[i]);
          if (keep1) _mm512_mask_storeu_ps(base + (p + 1) * kPackNR * C - first, keep1, v[i]);
        }
      }
    }
  });
}

// Y = A^T q A of the chunk's GEMM results q [36][M][ldq], the epilogue, the stores (rows < r1).
void output_transform4(const float* q, int64_t M, int64_t ldq, int64_t H, int64_t W, int64_t r0, int64_t r1, int64_t TW,
                       int64_t t0, int64_t n, const OutputStage& ep, float* y) {
  const __m512i lo_idx = _mm512_set_epi32(23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  const __m512i hi_idx = _mm512_set_epi32(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8);
  const __m512i pair_lo = _mm512_set_epi64(11, 3, 10, 2, 9, 1, 8, 0), pair_hi = _mm512_set_epi64(15, 7, 14, 6, 13, 5, 12, 4);
  const int64_t qs = M * ldq;
  for_each_group(nullptr, t0, n, TW, [&](int64_t ty, int64_t tx, int64_t j, int64_t L) {
    const __mmask16 in = lanes(L);
    const int64_t ox = 4 * tx;
    __mmask16 sm[4];
    for (int k = 0; k < 4; ++k) sm[k] = row_mask(ox + 16 * k, W) & lanes(std::max<int64_t>(0, 4 * L - 16 * k));
    const __mmask16 pm[2] = {static_cast<__mmask16>(row_mask(ox / 2, W / 2) & lanes(2 * L)),
                             static_cast<__mmask16>(row_mask(ox / 2 + 16, W / 2) & lanes(std::max<int64_t>(0, 2 * L - 16)))};
    for (int64_t m = 0; m < M; ++m) {
      const float* qm = q + m * ldq + j;
      __m512 s[6][4];
      for (int i = 0; i < 6; ++i) {
        __m512 row[6];
        for (int k = 0; k < 6; ++k) row[k] = _mm512_maskz_loadu_ps(in, qm + (6 * i + k) * qs);
        output6<VecOps>(row, s[i]);
      }
      __m512 o[4][4];  // [a][b]: output (r0 + 4 ty + a, 4 tx + b)
      for (int b = 0; b < 4; ++b) {
        const __m512 col[6] = {s[0][b], s[1][b], s[2][b], s[3][b], s[4][b], s[5][b]};
        __m512 ob[4];
        output6<VecOps>(col, ob);
        for (int a = 0; a < 4; ++a) o[a][b] = ob[a];
      }
      const __m512 bias = _mm512_set1_ps(ep.bias ? ep.bias[m] : 0.f);
      const __m512 scale = _mm512_set1_ps(ep.scale ? ep.scale[m] : 1.f), shift = _mm512_set1_ps(ep.shift ? ep.shift[m] : 0.f);
      for (int a = 0; a < 4; ++a)
        for (int b = 0; b < 4; ++b) {
          __m512 e = _mm512_add_ps(o[a][b], bias);
          if (ep.relu) e = _mm512_max_ps(e, _mm512_setzero_ps());
          if (ep.scale || ep.shift) e = _mm512_fmadd_ps(scale, e, shift);
          o[a][b] = e;
        }
      if (ep.pool2) {
        // pool4's order: std::max(p, q) is VMAXPS(q, p) (the second operand on equals and NaN).
        for (int a = 0; a < 4; a += 2) {
          const int64_t oy = r0 + 4 * ty + a;
          if (oy >= r1) break;
          __m512 p[2];
          for (int b = 0; b < 4; b += 2)
            p[b / 2] = _mm512_max_ps(_mm512_max_ps(o[a + 1][b + 1], o[a + 1][b]), _mm512_max_ps(o[a][b + 1], o[a][b]));
          float* dst = y + (m * (H / 2) + oy / 2) * (W / 2) + ox / 2;
          _mm512_mask_storeu_ps(dst, pm[0], _mm512_permutex2var_ps(p[0], lo_idx, p[1]));
          if (pm[1]) _mm512_mask_storeu_ps(dst + 16, pm[1], _mm512_permutex2var_ps(p[0], hi_idx, p[1]));
        }
        continue;
      }
      for (int a = 0; a < 4; ++a) {
        const int64_t oy = r0 + 4 * ty + a;
        if (oy >= r1) break;
        const __m512* v = o[a];
        // Lanes are tiles, outputs run 4 per tile: interleave v[0..3] into 64 consecutive columns.
        const __m512 lo01 = _mm512_permutex2var_ps(v[0], lo_idx, v[1]), hi01 = _mm512_permutex2var_ps(v[0], hi_idx, v[1]);
        const __m512 lo23 = _mm512_permutex2var_ps(v[2], lo_idx, v[3]), hi23 = _mm512_permutex2var_ps(v[2], hi_idx, v[3]);
        const __m512 out[4] = {
            _mm512_castpd_ps(_mm512_permutex2var_pd(_mm512_castps_pd(lo01), pair_lo, _mm512_castps_pd(lo23))),
            _mm512_castpd_ps(_mm512_permutex2var_pd(_mm512_castps_pd(lo01), pair_hi, _mm512_castps_pd(lo23))),
            _mm512_castpd_ps(_mm512_permutex2var_pd(_mm512_castps_pd(hi01), pair_lo, _mm512_castps_pd(hi23))),
            _mm512_castpd_ps(_mm512_permutex2var_pd(_mm512_castps_pd(hi01), pair_hi, _mm512_castps_pd(hi23)))};
        float* dst = y + (m * H + oy) * W + ox;
        for (int k = 0; k < 4; ++k)
          if (sm[k]) _mm512_mask_storeu_ps(dst + 16 * k, sm[k], out[k]);
      }
    }
  });
}

void run4(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1, const OutputStage& ep,
          float* y) {
  const int64_t M = u.M, C = u.C, TW = (W + 3) / 4, T = (r1 - r0 + 3) / 4 * TW;
  // Tiles per chunk: its 36 transformed inputs and 36 GEMM results within ~1 MiB (L2), whole panels.
  const int64_t nt = std::clamp<int64_t>((1 << 20) / (4 * 36 * (C + M)) / kPackNR * kPackNR, kPackNR, 4 * kPackNR);
  const int64_t chunks = (T + nt - 1) / nt;
  const size_t apanel = packed_a_floats(M, C), vstride = packed_b_floats(C, nt);
  parallel_for(0, chunks, 1, [&](int64_t k0, int64_t k1) {
    auto& vp = scratch<2>(36 * vstride);
    auto& q = scratch<3>(static_cast<size_t>(36 * M * nt));
    for (int64_t k = k0; k < k1; ++k) {
      const int64_t t0 = k * nt, n = std::min(nt, T - t0);
      input_transform4(x, C, H, W, r0, TW, t0, n, vp.data(), static_cast<int64_t>(vstride));
      for (int xi = 0; xi < 36; ++xi)
        gemm_packed(M, n, C, u.packed.data() + xi * apanel, vp.data() + xi * vstride, q.data() + xi * M * nt, nt, nullptr,
                    false, false);
      output_transform4(q.data(), M, nt, H, W, r0, r1, TW, t0, n, ep, y);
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

void winograd4_conv3x3_rows(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1,
                            const OutputStage& ep, float* y) {
  check_args4("winograd4_conv3x3_rows", u, H, W, r0, r1, ep);
  if (r1 > r0) run4(u, x, H, W, r0, r1, ep, y);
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

void winograd4_conv3x3_rows(const Winograd4Weights& u, const float* x, int64_t H, int64_t W, int64_t r0, int64_t r1,
                            const OutputStage& ep, float* y) {
  winograd4_conv3x3_rows_reference(u, x, H, W, r0, r1, ep, y);
}

#endif

}  // namespace evn
