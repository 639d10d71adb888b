#pragma once
// The convolution shape sweep the fp32 and bf16 kernel tests share.
#include <cstdint>
#include <vector>

namespace evn::test {

struct ConvCase {
  int64_t N, C, H, W, M, K, S, P;  // batch, in channels, height, width, out channels, kernel, stride, padding
};

// Hot paths (3x3/s1/p1 and 1x1), channel counts around SIMD widths (17), odd sizes, stride 2,
// batch 1 and many, spatial sizes around the im2col tile.
inline std::vector<ConvCase> conv_cases() {
  std::vector<ConvCase> v;
  for (int64_t C : {1, 3, 17})
    for (int64_t M : {1, 16, 65})
      for (int64_t HW : {1, 5, 12}) v.push_back({2, C, HW, HW + 3, M, 3, 1, 1});
  for (int64_t C : {4, 17}) v.push_back({1, C, 9, 7, 8, 1, 1, 0});
  v.push_back({3, 5, 11, 13, 7, 3, 2, 1});
  v.push_back({1, 6, 10, 9, 5, 5, 2, 2});
  v.push_back({1, 4, 8, 8, 3, 2, 1, 0});
  v.push_back({1, 3, 7, 7, 4, 3, 1, 0});
  v.push_back({2, 8, 40, 37, 16, 3, 1, 1});  // several im2col tiles per image
  v.push_back({5, 2, 6, 6, 3, 1, 2, 0});     // 1x1 stride 2
  return v;
}

}  // namespace evn::test
