#include "core/pad.h"

#include <algorithm>

#include "core/parallel.h"

namespace evn {

Padding pad_to_multiple(int64_t H, int64_t W, int64_t m) {
  if (m < 1 || H < 1 || W < 1) fail("pad_to_multiple", "invalid size ", H, "x", W, " multiple ", m);
  const int64_t ph = (m - H % m) % m, pw = (m - W % m) % m;
  return {ph / 2, ph - ph / 2, pw / 2, pw - pw / 2};
}

namespace {
template <class T>
void check(const char* op, const TensorT<T>& small, const TensorT<T>& big, const Padding& p) {
  check_ndim(op, "unpadded", small, 4);
  if (p.top < 0 || p.bottom < 0 || p.left < 0 || p.right < 0)
    fail(op, "negative padding ", p.top, ",", p.bottom, ",", p.left, ",", p.right);
  check_shape(op, "padded", big,
              {small.dim(0), small.dim(1), small.dim(2) + p.top + p.bottom,
               small.dim(3) + p.left + p.right});
}
}  // namespace

template <class T>
void pad2d_forward(const TensorT<T>& x, const Padding& p, PadMode mode, TensorT<T>& y) {
  check("pad2d_forward", x, y, p);
  const int64_t H = x.dim(2), W = x.dim(3), OH = y.dim(2), OW = y.dim(3);
  parallel_for(0, x.dim(0) * x.dim(1), 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc) {
      const T* xp = x.data() + nc * H * W;
      T* yp = y.data() + nc * OH * OW;
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          const int64_t ih = oh - p.top, iw = ow - p.left;
          const bool inside = ih >= 0 && ih < H && iw >= 0 && iw < W;
          if (mode == PadMode::kZero) {
            yp[oh * OW + ow] = inside ? xp[ih * W + iw] : T(0);
          } else {
            yp[oh * OW + ow] = xp[std::clamp<int64_t>(ih, 0, H - 1) * W + std::clamp<int64_t>(iw, 0, W - 1)];
          }
        }
    }
  });
}

template <class T>
void pad2d_backward(const TensorT<T>& dy, const Padding& p, PadMode mode, TensorT<T>& dx) {
  check("pad2d_backward", dx, dy, p);
  const int64_t H = dx.dim(2), W = dx.dim(3), OH = dy.dim(2), OW = dy.dim(3);
  parallel_for(0, dx.dim(0) * dx.dim(1), 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc) {
      const T* dp = dy.data() + nc * OH * OW;
      T* xp = dx.data() + nc * H * W;
      std::fill(xp, xp + H * W, T(0));
      for (int64_t oh = 0; oh < OH; ++oh)
        for (int64_t ow = 0; ow < OW; ++ow) {
          const int64_t ih = oh - p.top, iw = ow - p.left;
          const bool inside = ih >= 0 && ih < H && iw >= 0 && iw < W;
          if (mode == PadMode::kZero) {
            if (inside) xp[ih * W + iw] += dp[oh * OW + ow];
          } else {
            xp[std::clamp<int64_t>(ih, 0, H - 1) * W + std::clamp<int64_t>(iw, 0, W - 1)] += dp[oh * OW + ow];
          }
        }
    }
  });
}

template void pad2d_forward<float>(const Tensor&, const Padding&, PadMode, Tensor&);
template void pad2d_forward<double>(const TensorD&, const Padding&, PadMode, TensorD&);
template void pad2d_backward<float>(const Tensor&, const Padding&, PadMode, Tensor&);
template void pad2d_backward<double>(const TensorD&, const Padding&, PadMode, TensorD&);

}  // namespace evn
