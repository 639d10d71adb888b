#pragma once
// One thread setting for the whole engine, and parallel_for over oneTBB.
// Determinism: callers partition the OUTPUT into fixed blocks that do not depend on scheduling,
// so a run repeats bit for bit at a fixed thread count (most kernels: at any thread count).
#include <cstdint>
#include <functional>

namespace evn {

// Sets oneTBB's max_allowed_parallelism (global_control) and Eigen's thread count. n <= 0: all cores.
void set_num_threads(int n);
int num_threads();
int hardware_threads();

// Calls fn(i0, i1) on disjoint blocks of [begin, end) of size <= grain (fixed block boundaries).
void parallel_for(int64_t begin, int64_t end, int64_t grain,
                  const std::function<void(int64_t, int64_t)>& fn);

}  // namespace evn
