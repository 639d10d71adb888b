#include "core/parallel.h"

#include <tbb/blocked_range.h>
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>

#include <Eigen/Core>
#include <memory>
#include <mutex>
#include <thread>

#include "core/error.h"

namespace evn {
namespace {
std::mutex g_mu;
std::unique_ptr<tbb::global_control> g_control;
int g_threads = 0;
}  // namespace

int hardware_threads() {
  unsigned h = std::thread::hardware_concurrency();
  return h ? static_cast<int>(h) : 1;
}

void set_num_threads(int n) {
  std::lock_guard<std::mutex> lock(g_mu);
  if (n <= 0) n = hardware_threads();
  g_control.reset();
  g_control = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                    static_cast<size_t>(n));
  // Eigen runs single-threaded inside our tasks: we own the parallelism (see PERF.md).
  Eigen::setNbThreads(1);
  g_threads = n;
}

int num_threads() {
  std::lock_guard<std::mutex> lock(g_mu);
  return g_threads ? g_threads : hardware_threads();
}

void parallel_for(int64_t begin, int64_t end, int64_t grain,
                  const std::function<void(int64_t, int64_t)>& fn) {
  if (end <= begin) return;
  if (grain < 1) grain = 1;
  int64_t nblocks = (end - begin + grain - 1) / grain;
  if (nblocks == 1) {
    fn(begin, end);
    return;
  }
  // Blocks have fixed boundaries (b*grain), so which thread runs one never changes its result.
  tbb::parallel_for(
      tbb::blocked_range<int64_t>(0, nblocks, 1),
      [&](const tbb::blocked_range<int64_t>& r) {
        for (int64_t b = r.begin(); b < r.end(); ++b) {
          int64_t i0 = begin + b * grain;
          int64_t i1 = std::min(end, i0 + grain);
          fn(i0, i1);
        }
      },
      tbb::simple_partitioner());
}

}  // namespace evn
