#include "core/depth_to_space.h"

#include "core/parallel.h"

namespace evn {
namespace {
template <class T, bool kForward>
void shuffle(const char* op, const TensorT<T>& src, int64_t r, TensorT<T>& dst) {
  if (r < 1) fail(op, "block size must be >= 1, got ", r);
  // Geometry from the packed (depth) side.
  const TensorT<T>& packed = kForward ? src : dst;
  const TensorT<T>& spread = kForward ? dst : src;
  check_ndim(op, "packed", packed, 4);
  if (packed.dim(1) % (r * r) != 0)
    fail(op, "channels ", packed.dim(1), " not divisible by r*r = ", r * r, " in shape ",
         shape_str(packed.shape()));
  const int64_t N = packed.dim(0), C = packed.dim(1) / (r * r), H = packed.dim(2), W = packed.dim(3);
  check_shape(op, "spatial", spread, {N, C, H * r, W * r});
  parallel_for(0, N * C, 1, [&](int64_t a, int64_t b) {
    for (int64_t nc = a; nc < b; ++nc) {
      const int64_t n = nc / C, c = nc % C;
      for (int64_t dy = 0; dy < r; ++dy)
        for (int64_t dx = 0; dx < r; ++dx) {
          const int64_t pc = (n * C + c) * r * r + dy * r + dx;
          for (int64_t h = 0; h < H; ++h)
            for (int64_t w = 0; w < W; ++w) {
              const int64_t pi = (pc * H + h) * W + w;
              const int64_t si = (nc * H * r + h * r + dy) * W * r + w * r + dx;
              if constexpr (kForward) dst[si] = src[pi];
              else dst[pi] = src[si];
            }
        }
    }
  });
}
}  // namespace

template <class T> void depth_to_space(const TensorT<T>& x, int64_t r, TensorT<T>& y) {
  shuffle<T, true>("depth_to_space", x, r, y);
}
template <class T> void space_to_depth(const TensorT<T>& y, int64_t r, TensorT<T>& x) {
  shuffle<T, false>("space_to_depth", y, r, x);
}

template void depth_to_space<float>(const Tensor&, int64_t, Tensor&);
template void depth_to_space<double>(const TensorD&, int64_t, TensorD&);
template void space_to_depth<float>(const Tensor&, int64_t, Tensor&);
template void space_to_depth<double>(const TensorD&, int64_t, TensorD&);

}  // namespace evn
