#pragma once
// Internal: BatchNorm's per-channel passes, one process or data-parallel. sums(c, out) writes
// channel c's K partial sums (over this process's images); finish(c, local, global, cnt) then uses
// them. Without a cross-process reducer (core/batchnorm.h) each channel is summed and finished in
// one go (cache-hot, global == local). With one, every channel is summed first, the C x K sums and
// the count go through the reducer once, and finish sees the whole batch's sums and count.
#include <cstdint>
#include <vector>

#include "core/batchnorm.h"
#include "core/parallel.h"

namespace evn::detail {

template <int K, class Sums, class Finish>
void channel_pass(int64_t C, double local_count, Sums&& sums, Finish&& finish) {
  const ChannelSumReducer reduce = channel_sum_reducer();
  if (!reduce) {
    parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
      for (int64_t c = c0; c < c1; ++c) {
        double s[K];
        sums(c, s);
        finish(c, s, s, local_count);
      }
    });
    return;
  }
  std::vector<double> local(static_cast<size_t>(C * K + 1));
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) sums(c, local.data() + c * K);
  });
  local[static_cast<size_t>(C * K)] = local_count;
  std::vector<double> global = local;
  reduce(global.data(), global.size());
  const double count = global[static_cast<size_t>(C * K)];
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) finish(c, local.data() + c * K, global.data() + c * K, count);
  });
}

// Two dependent sums per channel (BatchNorm's forward: the mean, then the squared deviations
// from it): sums1(c, out) -> K1 sums; sums2(c, global1, count, out) -> K2 sums given the first
// ones' global values; finish(c, global1, global2, count). One process: per channel in one go.
template <int K1, int K2, class Sums1, class Sums2, class Finish>
void channel_pass2(int64_t C, double local_count, Sums1&& sums1, Sums2&& sums2, Finish&& finish) {
  const ChannelSumReducer reduce = channel_sum_reducer();
  if (!reduce) {
    parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
      for (int64_t c = c0; c < c1; ++c) {
        double a[K1], b[K2];
        sums1(c, a);
        sums2(c, a, local_count, b);
        finish(c, a, b, local_count);
      }
    });
    return;
  }
  std::vector<double> a(static_cast<size_t>(C * K1 + 1)), b(static_cast<size_t>(C * K2));
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) sums1(c, a.data() + c * K1);
  });
  a[static_cast<size_t>(C * K1)] = local_count;
  reduce(a.data(), a.size());
  const double count = a[static_cast<size_t>(C * K1)];
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) sums2(c, a.data() + c * K1, count, b.data() + c * K2);
  });
  reduce(b.data(), b.size());
  parallel_for(0, C, 1, [&](int64_t c0, int64_t c1) {
    for (int64_t c = c0; c < c1; ++c) finish(c, a.data() + c * K1, b.data() + c * K2, count);
  });
}

}  // namespace evn::detail
