#pragma once
// Internal: sums in double over 8 fixed lanes (i mod 8), then the lanes in order. The compiler
// vectorises the lane loop, and the result does not depend on how work is split over threads.
#include <cstdint>

namespace evn::detail {

template <class F>
double lane_sum(int64_t n, F&& f) {  // f(i) gives term i
  double acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
  int64_t i = 0;
  for (; i + 8 <= n; i += 8)
    for (int l = 0; l < 8; ++l) acc[l] += f(i + l);
  for (; i < n; ++i) acc[i % 8] += f(i);
  double s = 0;
  for (int l = 0; l < 8; ++l) s += acc[l];
  return s;
}

}  // namespace evn::detail
