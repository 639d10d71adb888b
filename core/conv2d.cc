#include "core/conv2d.h"

#include <algorithm>
#include <type_traits>
#include <vector>

#include "core/conv3x3_bf16.h"
#include "core/gemm.h"
#include "core/gemm_packed.h"
#include "core/gemm_packed_bf16.h"
#include "core/parallel.h"


namespace evn {

void Conv2dParams::check() const {
  if (stride_h < 1 || stride_w < 1 || pad_h < 0 || pad_w < 0)
    fail("conv2d", "invalid params stride=", stride_h, "x", stride_w, " pad=", pad_h, "x", pad_w);
}

Shape conv2d_output_shape(const Shape& x, const Shape& w, const Conv2dParams& p) {
  ConvShape s{x[1], x[2], x[3], w[2], w[3], p.stride_h, p.stride_w, p.pad_h, p.pad_w};
  return {x[0], w[0], s.OH(), s.OW()};
}

template <class T>
ConvShape conv2d_shape(const char* op, const TensorT<T>& x, const TensorT<T>& w,
                       const Conv2dParams& p) {
  p.check();
  check_ndim(op, "input", x, 4);
  check_ndim(op, "weight", w, 4);
  if (x.dim(1) != w.dim(1))
    fail(op, "input ", shape_str(x.shape()), " has ", x.dim(1), " channels, weight ",
         shape_str(w.shape()), " expects ", w.dim(1));
  ConvShape s{x.dim(1), x.dim(2), x.dim(3), w.dim(2), w.dim(3),
              p.stride_h, p.stride_w, p.pad_h, p.pad_w};
  s.check(op);
  return s;
}

double conv2d_flops(const Shape& x, const Shape& w, const Conv2dParams& p) {
  Shape y = conv2d_output_shape(x, w, p);
  return 2.0 * static_cast<double>(y[0]) * y[1] * y[2] * y[3] * w[1] * w[2] * w[3];
}

namespace {

// Columns per im2col tile: the tile (K x cols) stays in L2 while the GEMM consumes it.
int64_t tile_cols(int64_t K, int64_t P, int64_t budget_bytes = 192 * 1024) {
  int64_t cols = (budget_bytes / static_cast<int64_t>(sizeof(float))) / std::max<int64_t>(K, 1);
  cols = std::clamp<int64_t>(cols / kPackNR * kPackNR, 2 * kPackNR, 48 * kPackNR);
  return std::min(cols, P);
}

// Per-thread buffers that grow once and are reused: no allocation per tile. Slot tells them apart.
template <class T, int kSlot = 0>
std::vector<T>& scratch(size_t n) {
  thread_local std::vector<T> buf;
  if (buf.size() < n) buf.resize(n);
  return buf;
}

// w [M, C, 3, 3] packed for the direct bf16 kernel (transpose_flip: grad-input's weights) into
// the per-thread buffer: the training step's changing weights, without fresh pages each call.
const std::vector<uint32_t>& direct_weights(const TensorT<float>& w, int64_t C, bool transpose_flip) {
  const int64_t M = w.dim(0);
  auto& wp = scratch<uint32_t, 5>(static_cast<size_t>(conv3x3_weights_bf16_words(M, C, transpose_flip)));
  pack_conv3x3_weights_bf16(w.data(), M, C, transpose_flip, wp.data());
  return wp;
}

bool is_pointwise(const ConvShape& s) {
  return s.KH == 1 && s.KW == 1 && s.SH == 1 && s.SW == 1 && s.PH == 0 && s.PW == 0;
}

// Columns [p0, p1) of image xn's im2col matrix as (pointer, row stride): the input itself for
// 1x1/s1/p0, else built into this thread's scratch buffer.
template <class T>
std::pair<const T*, int64_t> columns(const T* xn, const ConvShape& s, int64_t p0, int64_t p1) {
  if (is_pointwise(s)) return {xn + p0, s.P()};
  auto& col = scratch<T>(static_cast<size_t>(s.K() * (p1 - p0)));
  im2col(xn, s, p0, p1, col.data(), p1 - p0);
  return {col.data(), p1 - p0};
}

constexpr int64_t kWeightGradTileBytes = 768 * 1024;

// Whether this call runs the bf16 kernel: float only, and only where it is compiled in.
template <class T>
bool use_bf16(const char* op, Precision prec) {
  if (prec == Precision::kFp32) return false;
  if constexpr (!std::is_same_v<T, float>) fail(op, "bf16 precision is for float tensors only");
  return effective_precision(prec) == Precision::kBf16;
}

// C[M, N] = op(A)[M, K] B[K, N] in bf16 (B stored [K, N], ldb), parallel over fixed column tiles.
void gemm_bf16_tiled(Trans ta, int64_t M, int64_t N, int64_t K, const float* A, int64_t lda, const float* B,
                     int64_t ldb, float* C, int64_t ldc) {
  std::vector<uint32_t> ap(packed_a_bf16_words(M, K));
  pack_a_bf16(ta, M, K, A, lda, ap.data());
  const int64_t tile = tile_cols(K, N);
  parallel_for(0, (N + tile - 1) / tile, 1, [&](int64_t t0, int64_t t1) {
    for (int64_t t = t0; t < t1; ++t) {
      const int64_t n0 = t * tile, n1 = std::min(N, n0 + tile);
      auto& bp = scratch<uint32_t, 3>(packed_b_bf16_words(K, n1 - n0));
      pack_b_bf16(Trans::kNo, K, n1 - n0, B + n0, ldb, bp.data());
      gemm_packed_bf16(M, n1 - n0, K, ap.data(), bp.data(), C + n0, ldc, nullptr, false);
    }
  });
}

}  // namespace

template <class T>
void conv2d_forward(const TensorT<T>& x, const TensorT<T>& w, const TensorT<T>* b,
                    const Conv2dParams& p, TensorT<T>& y, Precision prec, bool relu) {
  const ConvShape s = conv2d_shape("conv2d_forward", x, w, p);
  const int64_t N = x.dim(0), M = w.dim(0), K = s.K(), P = s.P();
  check_shape("conv2d_forward", "output", y, {N, M, s.OH(), s.OW()});
  if (b) check_shape("conv2d_forward", "bias", *b, {M});
  const int64_t tile = tile_cols(K, P);
  const int64_t ntiles = (P + tile - 1) / tile;
  const bool bf16 = use_bf16<T>("conv2d_forward", prec);
  if constexpr (std::is_same_v<T, float>) {
    if (bf16 && conv3x3_direct_bf16_supported(s)) {  // the event branch's 3x3 layers: no im2col at all
      const std::vector<uint32_t>& wp = direct_weights(w, s.C, false);
      for (int64_t n = 0; n < N; ++n)
        conv3x3_direct_bf16(x.data() + n * s.C * s.H * s.W, s, wp, M, b ? b->data() : nullptr, relu,
                            y.data() + n * M * P);
      return;
    }
    if (bf16) {
      // As the fp32 path below, with the operands rounded to bf16 pairs while packing.
      std::vector<uint32_t> wp(packed_a_bf16_words(M, K));
      pack_a_bf16(Trans::kNo, M, K, w.data(), K, wp.data());
      parallel_for(0, N * ntiles, 1, [&](int64_t i0, int64_t i1) {
        for (int64_t it = i0; it < i1; ++it) {
          const int64_t n = it / ntiles, p0 = (it % ntiles) * tile, p1 = std::min(P, p0 + tile);
          const float* xn = x.data() + n * s.C * s.H * s.W;
          auto& bp = scratch<uint32_t, 3>(packed_b_bf16_words(K, p1 - p0));
          if (s.SH == 1 && s.SW == 1 && !is_pointwise(s)) {
            pack_b_bf16_im2col(xn, s, p0, p1, bp.data());  // no fp32 column buffer
          } else {
            const auto [colp, ldcol] = columns(xn, s, p0, p1);
            pack_b_bf16(Trans::kNo, K, p1 - p0, colp, ldcol, bp.data());
          }
          gemm_packed_bf16(M, p1 - p0, K, wp.data(), bp.data(), y.data() + n * M * P + p0, P,
                           b ? b->data() : nullptr, false, relu);
        }
      });
      return;
    }
    if (packed_gemm_available()) {
      // Weights packed once for all tiles; each tile's columns packed into 48-wide panels.
      std::vector<float> wp(packed_a_floats(M, K));
      pack_a(Trans::kNo, M, K, w.data(), K, wp.data());
      parallel_for(0, N * ntiles, 1, [&](int64_t i0, int64_t i1) {
        for (int64_t it = i0; it < i1; ++it) {
          const int64_t n = it / ntiles, p0 = (it % ntiles) * tile, p1 = std::min(P, p0 + tile);
          const auto [colp, ldcol] = columns(x.data() + n * s.C * s.H * s.W, s, p0, p1);
          auto& bp = scratch<float, 1>(packed_b_floats(K, p1 - p0));
          pack_b(Trans::kNo, K, p1 - p0, colp, ldcol, bp.data());
          gemm_packed(M, p1 - p0, K, wp.data(), bp.data(), y.data() + n * M * P + p0, P,
                      b ? b->data() : nullptr, false, relu);
        }
      });
      return;
    }
  }
  // One work item = one (image, column tile); each writes a disjoint block of y.
  parallel_for(0, N * ntiles, 1, [&](int64_t i0, int64_t i1) {
    for (int64_t it = i0; it < i1; ++it) {
      const int64_t n = it / ntiles, p0 = (it % ntiles) * tile, p1 = std::min(P, p0 + tile);
      const T* xn = x.data() + n * s.C * s.H * s.W;
      T* yn = y.data() + n * M * P + p0;
      const auto [colp, ldcol] = columns(xn, s, p0, p1);
      if (b) {
        for (int64_t m = 0; m < M; ++m) std::fill(yn + m * P, yn + m * P + (p1 - p0), (*b)[m]);
      }
      gemm_serial(Trans::kNo, Trans::kNo, M, p1 - p0, K, T(1), w.data(), K, colp, ldcol,
                  b ? T(1) : T(0), yn, P);
      if (relu)
        for (int64_t m = 0; m < M; ++m)
          for (int64_t q = 0; q < p1 - p0; ++q) yn[m * P + q] = std::max(yn[m * P + q], T(0));
    }
  });
}

template <class T>
void conv2d_backward_input(const TensorT<T>& dy, const TensorT<T>& w, const Conv2dParams& p,
                           TensorT<T>& dx, Precision prec) {
  check_ndim("conv2d_backward_input", "grad_output", dy, 4);
  check_ndim("conv2d_backward_input", "grad_input", dx, 4);
  const ConvShape s = conv2d_shape("conv2d_backward_input", dx, w, p);
  const int64_t N = dx.dim(0), M = w.dim(0), K = s.K(), P = s.P();
  check_shape("conv2d_backward_input", "grad_output", dy, {N, M, s.OH(), s.OW()});
  const int64_t HW = s.H * s.W;
  if constexpr (std::is_same_v<T, float>) {
    // bf16 3x3: the direct kernel with the flipped, transposed weights packed straight from w.
    const ConvShape sb{M, s.OH(), s.OW(), 3, 3, 1, 1, 1, 1};
    if (use_bf16<T>("conv2d_backward_input", prec) && conv3x3_direct_bf16_supported(s)) {
      const std::vector<uint32_t>& wp = direct_weights(w, s.C, /*transpose_flip=*/true);
      for (int64_t n = 0; n < N; ++n)
        conv3x3_direct_bf16(dy.data() + n * M * P, sb, wp, s.C, nullptr, false, dx.data() + n * s.C * HW);
      return;
    }
  }
  if (s.SH == 1 && s.SW == 1 && s.PH <= s.KH - 1 && s.PW <= s.KW - 1 && !is_pointwise(s)) {
    // Stride 1: dx = conv(dy, w flipped in space with in/out swapped, pad K-1-p): the fast path.
    TensorT<T> wt = TensorT<T>::empty({s.C, M, s.KH, s.KW});
    for (int64_t m = 0; m < M; ++m)
      for (int64_t c = 0; c < s.C; ++c)
        for (int64_t kh = 0; kh < s.KH; ++kh)
          for (int64_t kw = 0; kw < s.KW; ++kw)
            wt[((c * M + m) * s.KH + (s.KH - 1 - kh)) * s.KW + (s.KW - 1 - kw)] =
                w[((m * s.C + c) * s.KH + kh) * s.KW + kw];
    Conv2dParams q{1, 1, s.KH - 1 - s.PH, s.KW - 1 - s.PW};
    conv2d_forward<T>(dy, wt, nullptr, q, dx, prec);
    return;
  }
  const bool bf16 = use_bf16<T>("conv2d_backward_input", prec);
  (void)bf16;  // read only in the float instantiation
  // General: dcol = w^T dy per image (tiles over columns), then col2im (parallel over channels).
  dx.fill(T(0));
  const bool pw = is_pointwise(s);
  for (int64_t n = 0; n < N; ++n) {
    const T* dyn = dy.data() + n * M * P;
    T* dxn = dx.data() + n * s.C * HW;
    auto wt_dy = [&](T* out) {  // out [K, P] = w^T dy
      if constexpr (std::is_same_v<T, float>) {
        if (bf16) return gemm_bf16_tiled(Trans::kYes, K, P, M, w.data(), K, dyn, P, out, P);
      }
      gemm(Trans::kYes, Trans::kNo, K, P, M, T(1), w.data(), K, dyn, P, T(0), out, P);
    };
    if (pw) {
      wt_dy(dxn);
      continue;
    }
    TensorT<T> dcol = TensorT<T>::empty({K, P});
    wt_dy(dcol.data());
    col2im(dcol.data(), s, P, dxn);
  }
}

namespace {
template <class T>
void bias_grad(const TensorT<T>& dy, int64_t N, int64_t M, int64_t P, TensorT<T>& db);

// The grad-weight reduction over fixed column tiles (im2col, then the packed or Eigen GEMM).
template <class T>
void weight_grad(const T* xdata, const ConvShape& s, int64_t N, const TensorT<T>& dy, TensorT<T>& dw, TensorT<T>* db,
                 bool bf16) {
  const int64_t M = dw.dim(0), K = s.K(), P = s.P();
  (void)bf16;  // read only in the float instantiation
  // Longer tiles here: the tile is the reduction length of each micro-kernel call.
  int64_t tile = tile_cols(K, P, kWeightGradTileBytes);
  // ...but at least 8 work items where the maps are small (the 1/8-resolution heads).
  const int64_t per_image = (8 + N - 1) / N;
  if ((P + tile - 1) / tile < per_image)
    tile = std::min(tile, std::max<int64_t>(2 * kPackNR, ((P + per_image - 1) / per_image + kPackNR - 1) / kPackNR * kPackNR));
  const int64_t ntiles = (P + tile - 1) / tile;
  const int64_t items = N * ntiles;
  // A fixed number of groups, each summing its items in order into its own partial dw, then the
  // partials are added in group order: the same bits at any thread count.
  const int64_t groups = std::min<int64_t>(items, 8);
  std::vector<TensorT<T>> partial(static_cast<size_t>(groups));
  parallel_for(0, groups, 1, [&](int64_t g0, int64_t g1) {
    for (int64_t g = g0; g < g1; ++g) {
      TensorT<T> acc({M, K});
      const int64_t a = items * g / groups, e = items * (g + 1) / groups;
      for (int64_t it = a; it < e; ++it) {
        const int64_t n = it / ntiles, p0 = (it % ntiles) * tile, p1 = std::min(P, p0 + tile);
        const auto [colp, ldcol] = columns(xdata + n * s.C * s.H * s.W, s, p0, p1);
        const T* dyp = dy.data() + n * M * P + p0;
        if constexpr (std::is_same_v<T, float>) {
          if (bf16) {  // the same reduction with bf16 pairs along the pixels
            auto& ap = scratch<uint32_t, 4>(packed_a_bf16_words(M, p1 - p0));
            auto& bp = scratch<uint32_t, 3>(packed_b_bf16_words(p1 - p0, K));
            pack_a_bf16(Trans::kNo, M, p1 - p0, dyp, P, ap.data());
            pack_b_bf16(Trans::kYes, p1 - p0, K, colp, ldcol, bp.data());
            gemm_packed_bf16(M, K, p1 - p0, ap.data(), bp.data(), acc.data(), K, nullptr, true);
            continue;
          }
          if (packed_gemm_available()) {
            // Reduction over the tile's pixels: A = dy tile [M, cols], B = col^T [cols, K].
            auto& ap = scratch<float, 2>(packed_a_floats(M, p1 - p0));
            auto& bp = scratch<float, 1>(packed_b_floats(p1 - p0, K));
            pack_a(Trans::kNo, M, p1 - p0, dyp, P, ap.data());
            pack_b(Trans::kYes, p1 - p0, K, colp, ldcol, bp.data());
            gemm_packed(M, K, p1 - p0, ap.data(), bp.data(), acc.data(), K, nullptr, true);
            continue;
          }
        }
        // acc[M,K] += dy[M, p0:p1] * col[K, p0:p1]^T
        gemm_serial(Trans::kNo, Trans::kYes, M, K, p1 - p0, T(1), dyp, P,
                    colp, ldcol, T(1), acc.data(), K);
      }
      partial[static_cast<size_t>(g)] = std::move(acc);
    }
  });
  dw.fill(T(0));
  for (const auto& pt : partial)
    for (int64_t i = 0; i < M * K; ++i) dw[i] += pt[i];
  if (db) bias_grad(dy, N, M, P, *db);
}

// db[m] = sum of dy over images and pixels: 16 fixed lanes (q mod 16), then the lanes in order,
// vectorised and thread-independent.
template <class T>
void bias_grad(const TensorT<T>& dy, int64_t N, int64_t M, int64_t P, TensorT<T>& db) {
  parallel_for(0, M, 8, [&](int64_t m0, int64_t m1) {
    for (int64_t m = m0; m < m1; ++m) {
      T acc[16] = {};
      for (int64_t n = 0; n < N; ++n) {
        const T* d = dy.data() + (n * M + m) * P;
        int64_t q = 0;
        for (; q + 16 <= P; q += 16)
          for (int l = 0; l < 16; ++l) acc[l] += d[q + l];
        for (; q < P; ++q) acc[q % 16] += d[q];
      }
      T sum = 0;
      for (int l = 0; l < 16; ++l) sum += acc[l];
      db[m] = sum;
    }
  });
}
}  // namespace

template <class T>
void conv2d_backward_weight(const TensorT<T>& x, const TensorT<T>& dy, const Conv2dParams& p,
                            TensorT<T>& dw, TensorT<T>* db, Precision prec) {
  const ConvShape s = conv2d_shape("conv2d_backward_weight", x, dw, p);
  check_shape("conv2d_backward_weight", "grad_output", dy, {x.dim(0), dw.dim(0), s.OH(), s.OW()});
  if (db) check_shape("conv2d_backward_weight", "grad_bias", *db, {dw.dim(0)});
  const bool bf16 = use_bf16<T>("conv2d_backward_weight", prec);
  if constexpr (std::is_same_v<T, float>) {
    // Wide 3x3 layers: the direct kernel, no im2col (on small maps the GEMM path is faster).
    if (bf16 && conv2d_bf16_direct_weight_grad(x.shape(), dw.shape(), p)) {
      conv3x3_weight_grad_bf16(x.data(), dy.data(), x.dim(0), s, dw.dim(0), dw.data());
      if (db) bias_grad(dy, x.dim(0), dw.dim(0), s.P(), *db);
      return;
    }
  }
  weight_grad<T>(x.data(), s, x.dim(0), dy, dw, db, bf16);
}

namespace {
// The direct path's geometry, or a failure naming the call and the shapes.
ConvShape direct_shape(const char* op, const Shape& xs, const Shape& ws, const Conv2dParams& p) {
  if (xs.size() != 4 || ws.size() != 4 || xs[1] != ws[1])
    fail(op, "input ", shape_str(xs), " and weight ", shape_str(ws), " do not match: need x [N,C,H,W] and w [M,C,KH,KW]");
  const ConvShape s{xs[1], xs[2], xs[3], ws[2], ws[3], p.stride_h, p.stride_w, p.pad_h, p.pad_w};
  if (!conv3x3_direct_bf16_supported(s))
    fail(op, "needs a 3x3 convolution with stride 1 and padding 1 and the AVX512_BF16 kernel; got weight ",
         shape_str(ws), " stride ", p.stride_h, "x", p.stride_w, " padding ", p.pad_h, "x", p.pad_w);
  return s;
}
}  // namespace

bool conv2d_bf16_direct(const Shape& xs, const Shape& ws, const Conv2dParams& p) {
  if (xs.size() != 4 || ws.size() != 4 || xs[1] != ws[1]) return false;
  return conv3x3_direct_bf16_supported(ConvShape{xs[1], xs[2], xs[3], ws[2], ws[3], p.stride_h, p.stride_w, p.pad_h, p.pad_w});
}

// Below this a narrow input's 9 C columns fill too little of the tile's 48 (C = 1: 9 of 48), as
// little as the GEMM path's, which then stays.
constexpr int64_t kNarrowDirectMinChannels = 8;

bool conv2d_bf16_direct_weight_grad(const Shape& xs, const Shape& ws, const Conv2dParams& p) {
  return conv2d_bf16_direct(xs, ws, p) &&
         conv3x3_weight_grad_bf16_supported(ConvShape{xs[1], xs[2], xs[3], 3, 3, 1, 1, 1, 1}) && xs[3] >= 16 &&
         (xs[1] % 16 == 0 || xs[1] >= kNarrowDirectMinChannels);
}

void conv2d_forward_bf16(const Bf16Source& x, const Shape& xs, const Tensor& w, const Tensor* b, Tensor& y, bool relu) {
  const char* op = "conv2d_forward_bf16";
  const ConvShape s = direct_shape(op, xs, w.shape(), Conv2dParams::same3x3());
  const int64_t N = xs[0], M = w.dim(0);
  check_shape(op, "output", y, {N, M, s.H, s.W});
  if (b) check_shape(op, "bias", *b, {M});
  const std::vector<uint32_t>& wp = direct_weights(w, s.C, false);
  for (int64_t n = 0; n < N; ++n)
    conv3x3_direct_bf16(x.offset(n * s.C * s.H * s.W), s, wp, M, b ? b->data() : nullptr, relu, y.data() + n * M * s.H * s.W);
}

void conv2d_forward_bf16_stats(const Bf16Source& x, const Shape& xs, const Tensor& w, const Tensor* b,
                               TensorT<uint16_t>& y16, std::vector<double>& sums, bool relu) {
  const char* op = "conv2d_forward_bf16_stats";
  const ConvShape s = direct_shape(op, xs, w.shape(), Conv2dParams::same3x3());
  const int64_t N = xs[0], M = w.dim(0);
  check_shape(op, "output", y16, {N, M, s.H, s.W});
  if (b) check_shape(op, "bias", *b, {M});
  const std::vector<uint32_t>& wp = direct_weights(w, s.C, false);
  sums.assign(static_cast<size_t>(2 * M), 0.0);
  for (int64_t n = 0; n < N; ++n)
    conv3x3_direct_bf16_stats(x.offset(n * s.C * s.H * s.W), s, wp, M, b ? b->data() : nullptr, relu,
                              y16.data() + n * M * s.H * s.W, sums.data());
}

void conv2d_backward_input_bf16(const Bf16Source& dy, const Tensor& w, Tensor& dx) {
  const ConvShape s = direct_shape("conv2d_backward_input_bf16", dx.shape(), w.shape(), Conv2dParams::same3x3());
  const int64_t N = dx.dim(0), M = w.dim(0), HW = s.H * s.W;
  const ConvShape sb{M, s.H, s.W, 3, 3, 1, 1, 1, 1};
  const std::vector<uint32_t>& wp = direct_weights(w, s.C, /*transpose_flip=*/true);
  for (int64_t n = 0; n < N; ++n)
    conv3x3_direct_bf16(dy.offset(n * M * HW), sb, wp, s.C, nullptr, false, dx.data() + n * s.C * HW);
}

void conv2d_backward_input_bf16(const Bf16Source& dy, const Tensor& w, TensorT<uint16_t>& dx) {
  const ConvShape s = direct_shape("conv2d_backward_input_bf16", dx.shape(), w.shape(), Conv2dParams::same3x3());
  const int64_t N = dx.dim(0), M = w.dim(0), HW = s.H * s.W;
  const ConvShape sb{M, s.H, s.W, 3, 3, 1, 1, 1, 1};
  const std::vector<uint32_t>& wp = direct_weights(w, s.C, /*transpose_flip=*/true);
  for (int64_t n = 0; n < N; ++n)
    conv3x3_direct_bf16_stats(dy.offset(n * M * HW), sb, wp, s.C, nullptr, false, dx.data() + n * s.C * HW, nullptr);
}

void conv2d_backward_weight_bf16(const Bf16Source& x, const Bf16Source& dy, const Shape& xs, Tensor& dw) {
  const char* op = "conv2d_backward_weight_bf16";
  const ConvShape s = direct_shape(op, xs, dw.shape(), Conv2dParams::same3x3());
  if (!conv2d_bf16_direct_weight_grad(xs, dw.shape(), Conv2dParams::same3x3()))
    fail(op, "needs W >= 16 and C % 16 == 0 or C >= 8; got input ", shape_str(xs));
  conv3x3_weight_grad_bf16(x, dy, xs[0], s, dw.dim(0), dw.data());
}

#define EVN_INST(T)                                                                            \
  template ConvShape conv2d_shape<T>(const char*, const TensorT<T>&, const TensorT<T>&,        \
                                     const Conv2dParams&);                                     \
  template void conv2d_forward<T>(const TensorT<T>&, const TensorT<T>&, const TensorT<T>*,     \
                                  const Conv2dParams&, TensorT<T>&, Precision, bool);          \
  template void conv2d_backward_input<T>(const TensorT<T>&, const TensorT<T>&,                 \
                                         const Conv2dParams&, TensorT<T>&, Precision);         \
  template void conv2d_backward_weight<T>(const TensorT<T>&, const TensorT<T>&,                \
                                          const Conv2dParams&, TensorT<T>&, TensorT<T>*, Precision);
EVN_INST(float)
EVN_INST(double)
#undef EVN_INST

}  // namespace evn
