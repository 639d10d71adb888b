#pragma once
// Naive reference kernels: the obvious loops, for tests to compare the fast kernels against.
// Same conventions as the fast kernels (see each kernel's header); no parallelism, no tricks.
#include <cmath>
#include <cstdint>

#include "core/pad.h"
#include "core/tensor.h"

namespace evn::ref {

// C[M,N] = A[M,K] B[K,N] (row-major, dense).
template <class T>
void gemm(int64_t M, int64_t N, int64_t K, const T* A, const T* B, T* C) {
  for (int64_t m = 0; m < M; ++m)
    for (int64_t n = 0; n < N; ++n) {
      double s = 0;
      for (int64_t k = 0; k < K; ++k) s += static_cast<double>(A[m * K + k]) * B[k * N + n];
      C[m * N + n] = static_cast<T>(s);
    }
}

// Direct convolution; b may be null.
template <class T>
TensorT<T> conv2d(const TensorT<T>& x, const TensorT<T>& w, const TensorT<T>* b, int64_t sh,
                  int64_t sw, int64_t ph, int64_t pw) {
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3);
  const int64_t M = w.dim(0), KH = w.dim(2), KW = w.dim(3);
  const int64_t OH = (H + 2 * ph - KH) / sh + 1, OW = (W + 2 * pw - KW) / sw + 1;
  TensorT<T> y({N, M, OH, OW});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t m = 0; m < M; ++m)
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          double s = b ? static_cast<double>((*b)[m]) : 0.0;
          for (int64_t c = 0; c < C; ++c)
            for (int64_t kh = 0; kh < KH; ++kh)
              for (int64_t kw = 0; kw < KW; ++kw) {
                const int64_t ih = oh * sh - ph + kh, iw = ow * sw - pw + kw;
                if (ih < 0 || ih >= H || iw < 0 || iw >= W) continue;
                s += static_cast<double>(w[((m * C + c) * KH + kh) * KW + kw]) *
                     x[((n * C + c) * H + ih) * W + iw];
              }
          y[((n * M + m) * OH + oh) * OW + ow] = static_cast<T>(s);
        }
  return y;
}

// Gradients of the direct convolution, by the same loops transposed.
template <class T>
void conv2d_backward(const TensorT<T>& x, const TensorT<T>& w, const TensorT<T>& dy, int64_t sh,
                     int64_t sw, int64_t ph, int64_t pw, TensorT<T>& dx, TensorT<T>& dw,
                     TensorT<T>& db) {
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3);
  const int64_t M = w.dim(0), KH = w.dim(2), KW = w.dim(3), OH = dy.dim(2), OW = dy.dim(3);
  dx = TensorT<T>(x.shape());
  dw = TensorT<T>(w.shape());
  db = TensorT<T>({M});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t m = 0; m < M; ++m)
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          const T g = dy[((n * M + m) * OH + oh) * OW + ow];
          db[m] += g;
          for (int64_t c = 0; c < C; ++c)
            for (int64_t kh = 0; kh < KH; ++kh)
              for (int64_t kw = 0; kw < KW; ++kw) {
                const int64_t ih = oh * sh - ph + kh, iw = ow * sw - pw + kw;
                if (ih < 0 || ih >= H || iw < 0 || iw >= W) continue;
                dw[((m * C + c) * KH + kh) * KW + kw] += g * x[((n * C + c) * H + ih) * W + iw];
                dx[((n * C + c) * H + ih) * W + iw] += g * w[((m * C + c) * KH + kh) * KW + kw];
              }
        }
}

// col[r, p] by the definition in core/im2col.h.
template <class T>
TensorT<T> im2col(const TensorT<T>& x3, int64_t KH, int64_t KW, int64_t sh, int64_t sw, int64_t ph,
                  int64_t pw) {
  const int64_t C = x3.dim(0), H = x3.dim(1), W = x3.dim(2);
  const int64_t OH = (H + 2 * ph - KH) / sh + 1, OW = (W + 2 * pw - KW) / sw + 1;
  TensorT<T> col({C * KH * KW, OH * OW});
  for (int64_t c = 0; c < C; ++c)
    for (int64_t kh = 0; kh < KH; ++kh)
      for (int64_t kw = 0; kw < KW; ++kw)
        for (int64_t oh = 0; oh < OH; ++oh)
          for (int64_t ow = 0; ow < OW; ++ow) {
            const int64_t ih = oh * sh - ph + kh, iw = ow * sw - pw + kw;
            if (ih >= 0 && ih < H && iw >= 0 && iw < W)
              col[((c * KH + kh) * KW + kw) * OH * OW + oh * OW + ow] = x3[(c * H + ih) * W + iw];
          }
  return col;
}

template <class T>
TensorT<T> relu(const TensorT<T>& x) {
  TensorT<T> y(x.shape());
  for (int64_t i = 0; i < x.numel(); ++i) y[i] = x[i] > 0 ? x[i] : T(0);
  return y;
}

// Train-mode batch norm output and the running-stat update, straight from the definitions.
template <class T>
TensorT<T> batchnorm2d_train(const TensorT<T>& x, const TensorT<T>& g, const TensorT<T>& b,
                             double momentum, double eps, TensorT<T>& rmean, TensorT<T>& rvar) {
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  TensorT<T> y(x.shape());
  for (int64_t c = 0; c < C; ++c) {
    double s = 0, ss = 0;
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) s += x[(n * C + c) * HW + i];
    const double mu = s / (N * HW);
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i) ss += std::pow(x[(n * C + c) * HW + i] - mu, 2);
    const double var = ss / (N * HW);
    for (int64_t n = 0; n < N; ++n)
      for (int64_t i = 0; i < HW; ++i)
        y[(n * C + c) * HW + i] =
            static_cast<T>(g[c] * (x[(n * C + c) * HW + i] - mu) / std::sqrt(var + eps) + b[c]);
    rmean[c] = static_cast<T>((1 - momentum) * rmean[c] + momentum * mu);
    rvar[c] = static_cast<T>((1 - momentum) * rvar[c] + momentum * ss / (N * HW - 1));
  }
  return y;
}

template <class T>
TensorT<T> batchnorm2d_eval(const TensorT<T>& x, const TensorT<T>& g, const TensorT<T>& b,
                            const TensorT<T>& rmean, const TensorT<T>& rvar, double eps) {
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  TensorT<T> y(x.shape());
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t i = 0; i < HW; ++i)
        y[(n * C + c) * HW + i] = static_cast<T>(
            g[c] * (x[(n * C + c) * HW + i] - rmean[c]) / std::sqrt(rvar[c] + eps) + b[c]);
  return y;
}

template <class T>
TensorT<T> maxpool2x2(const TensorT<T>& x) {
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3);
  TensorT<T> y({N, C, H / 2, W / 2});
  for (int64_t nc = 0; nc < N * C; ++nc)
    for (int64_t oh = 0; oh < H / 2; ++oh)
      for (int64_t ow = 0; ow < W / 2; ++ow) {
        T m = x[(nc * H + 2 * oh) * W + 2 * ow];
        for (int64_t d = 1; d < 4; ++d)
          m = std::max(m, x[(nc * H + 2 * oh + d / 2) * W + 2 * ow + d % 2]);
        y[(nc * (H / 2) + oh) * (W / 2) + ow] = m;
      }
  return y;
}

// The window index (2 * row + column) of each maximum, the first in window order on ties.
template <class T>
TensorT<uint8_t> maxpool2x2_argmax(const TensorT<T>& x) {
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3);
  TensorT<uint8_t> a({N, C, H / 2, W / 2});
  for (int64_t nc = 0; nc < N * C; ++nc)
    for (int64_t oh = 0; oh < H / 2; ++oh)
      for (int64_t ow = 0; ow < W / 2; ++ow) {
        int64_t best = 0;
        for (int64_t d = 1; d < 4; ++d)
          if (x[(nc * H + 2 * oh + d / 2) * W + 2 * ow + d % 2] >
              x[(nc * H + 2 * oh + best / 2) * W + 2 * ow + best % 2])
            best = d;
        a[(nc * (H / 2) + oh) * (W / 2) + ow] = static_cast<uint8_t>(best);
      }
  return a;
}

template <class T>
TensorT<T> softmax_channels(const TensorT<T>& x, bool log) {
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  TensorT<T> y(x.shape());
  for (int64_t n = 0; n < N; ++n)
    for (int64_t i = 0; i < HW; ++i) {
      double s = 0;
      for (int64_t c = 0; c < C; ++c) s += std::exp(static_cast<double>(x[(n * C + c) * HW + i]));
      for (int64_t c = 0; c < C; ++c) {
        const double v = x[(n * C + c) * HW + i];
        y[(n * C + c) * HW + i] = static_cast<T>(log ? v - std::log(s) : std::exp(v) / s);
      }
    }
  return y;
}

template <class T>
TensorT<T> depth_to_space(const TensorT<T>& x, int64_t r) {
  const int64_t N = x.dim(0), C = x.dim(1) / (r * r), H = x.dim(2), W = x.dim(3);
  TensorT<T> y({N, C, H * r, W * r});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t h = 0; h < H * r; ++h)
        for (int64_t w = 0; w < W * r; ++w)
          y.at({n, c, h, w}) = x.at({n, c * r * r + (h % r) * r + (w % r), h / r, w / r});
  return y;
}

template <class T>
TensorT<T> l2_normalize_channels(const TensorT<T>& x, double eps) {
  const int64_t N = x.dim(0), C = x.dim(1), HW = x.dim(2) * x.dim(3);
  TensorT<T> y(x.shape());
  for (int64_t n = 0; n < N; ++n)
    for (int64_t i = 0; i < HW; ++i) {
      double s = 0;
      for (int64_t c = 0; c < C; ++c) s += std::pow(static_cast<double>(x[(n * C + c) * HW + i]), 2);
      const double d = std::max(std::sqrt(s), eps);
      for (int64_t c = 0; c < C; ++c) y[(n * C + c) * HW + i] = static_cast<T>(x[(n * C + c) * HW + i] / d);
    }
  return y;
}

// Bilinear sampling as in core/bilinear.h: map [C,H,W], points [P,2] (u, v), out [P,C].
template <class T>
TensorT<T> bilinear_sample(const TensorT<T>& map, const TensorT<T>& pts) {
  const int64_t C = map.dim(0), H = map.dim(1), W = map.dim(2), P = pts.dim(0);
  TensorT<T> out({P, C});
  auto at = [&](int64_t c, int64_t y, int64_t x) -> double {
    return (x < 0 || x >= W || y < 0 || y >= H) ? 0.0 : static_cast<double>(map[(c * H + y) * W + x]);
  };
  for (int64_t p = 0; p < P; ++p) {
    const double u = pts[2 * p], v = pts[2 * p + 1];
    const int64_t x0 = static_cast<int64_t>(std::floor(u)), y0 = static_cast<int64_t>(std::floor(v));
    const double ax = u - x0, ay = v - y0;
    for (int64_t c = 0; c < C; ++c)
      out[p * C + c] = static_cast<T>((1 - ax) * (1 - ay) * at(c, y0, x0) + ax * (1 - ay) * at(c, y0, x0 + 1) +
                                      (1 - ax) * ay * at(c, y0 + 1, x0) + ax * ay * at(c, y0 + 1, x0 + 1));
  }
  return out;
}

template <class T>
TensorT<T> pad2d(const TensorT<T>& x, const Padding& p, PadMode mode) {
  const int64_t N = x.dim(0), C = x.dim(1), H = x.dim(2), W = x.dim(3);
  TensorT<T> y({N, C, H + p.top + p.bottom, W + p.left + p.right});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t c = 0; c < C; ++c)
      for (int64_t h = 0; h < y.dim(2); ++h)
        for (int64_t w = 0; w < y.dim(3); ++w) {
          int64_t ih = h - p.top, iw = w - p.left;
          if (mode == PadMode::kZero && (ih < 0 || ih >= H || iw < 0 || iw >= W)) continue;
          ih = std::min(std::max<int64_t>(ih, 0), H - 1);
          iw = std::min(std::max<int64_t>(iw, 0), W - 1);
          y.at({n, c, h, w}) = x.at({n, c, ih, iw});
        }
  return y;
}

}  // namespace evn::ref
