#include "core/bilinear.h"

#include <cmath>

#include "core/parallel.h"

namespace evn {
namespace {
struct Corners {
  int64_t x0, y0;
  double wx, wy;  // weight of x0+1, y0+1
};
template <class T>
Corners corners(const T* pt) {
  const double u = pt[0], v = pt[1];
  const double fx = std::floor(u), fy = std::floor(v);
  return {static_cast<int64_t>(fx), static_cast<int64_t>(fy), u - fx, v - fy};
}
template <class T>
void check(const char* op, const TensorT<T>& map, const TensorT<T>& points) {
  check_ndim(op, "map", map, 3);
  check_ndim(op, "points", points, 2);
  if (points.dim(1) != 2) fail(op, "points must be [P,2], got ", shape_str(points.shape()));
  for (int64_t i = 0; i < points.numel(); ++i)
    if (!std::isfinite(static_cast<double>(points[i])))
      fail(op, "point ", i / 2, " has a non-finite coordinate ", points[i]);
}
}  // namespace

template <class T>
void bilinear_sample(const TensorT<T>& map, const TensorT<T>& points, TensorT<T>& out) {
  check("bilinear_sample", map, points);
  const int64_t C = map.dim(0), H = map.dim(1), W = map.dim(2), P = points.dim(0);
  check_shape("bilinear_sample", "output", out, {P, C});
  parallel_for(0, P, 64, [&](int64_t a, int64_t b) {
    for (int64_t p = a; p < b; ++p) {
      const Corners k = corners(points.data() + 2 * p);
      T* o = out.data() + p * C;
      for (int64_t c = 0; c < C; ++c) o[c] = 0;
      for (int j = 0; j < 4; ++j) {
        const int64_t x = k.x0 + (j & 1), y = k.y0 + (j >> 1);
        if (x < 0 || x >= W || y < 0 || y >= H) continue;
        const T w = static_cast<T>(((j & 1) ? k.wx : 1 - k.wx) * ((j >> 1) ? k.wy : 1 - k.wy));
        const T* m = map.data() + y * W + x;
        for (int64_t c = 0; c < C; ++c) o[c] += w * m[c * H * W];
      }
    }
  });
}

template <class T>
void bilinear_sample_adjoint(const TensorT<T>& dout, const TensorT<T>& points, TensorT<T>& dmap) {
  check("bilinear_sample_adjoint", dmap, points);
  const int64_t C = dmap.dim(0), H = dmap.dim(1), W = dmap.dim(2), P = points.dim(0);
  check_shape("bilinear_sample_adjoint", "grad_output", dout, {P, C});
  parallel_for(0, C, 8, [&](int64_t c0, int64_t c1) {
    for (int64_t p = 0; p < P; ++p) {
      const Corners k = corners(points.data() + 2 * p);
      for (int j = 0; j < 4; ++j) {
        const int64_t x = k.x0 + (j & 1), y = k.y0 + (j >> 1);
        if (x < 0 || x >= W || y < 0 || y >= H) continue;
        const T w = static_cast<T>(((j & 1) ? k.wx : 1 - k.wx) * ((j >> 1) ? k.wy : 1 - k.wy));
        for (int64_t c = c0; c < c1; ++c) dmap[(c * H + y) * W + x] += w * dout[p * C + c];
      }
    }
  });
}

template void bilinear_sample<float>(const Tensor&, const Tensor&, Tensor&);
template void bilinear_sample<double>(const TensorD&, const TensorD&, TensorD&);
template void bilinear_sample_adjoint<float>(const Tensor&, const Tensor&, Tensor&);
template void bilinear_sample_adjoint<double>(const TensorD&, const TensorD&, TensorD&);

}  // namespace evn
