#include "core/cpu_peak.h"

#include <immintrin.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <algorithm>
#include <chrono>
#include <vector>

namespace evn {
namespace {

#if defined(__AVX512F__)
constexpr int kLanes = 16;
constexpr const char* kIsa = "avx512";
using V = __m512;
inline V vset(float x) { return _mm512_set1_ps(x); }
inline V vfma(V a, V b, V c) { return _mm512_fmadd_ps(a, b, c); }
inline float vsum(V a) { return _mm512_reduce_add_ps(a); }
#elif defined(__AVX2__) && defined(__FMA__)
constexpr int kLanes = 8;
constexpr const char* kIsa = "avx2";
using V = __m256;
inline V vset(float x) { return _mm256_set1_ps(x); }
inline V vfma(V a, V b, V c) { return _mm256_fmadd_ps(a, b, c); }
inline float vsum(V a) {
  alignas(32) float t[8];
  _mm256_store_ps(t, a);
  float s = 0;
  for (float x : t) s += x;
  return s;
}
#else
constexpr int kLanes = 1;
constexpr const char* kIsa = "scalar";
using V = float;
inline V vset(float x) { return x; }
inline V vfma(V a, V b, V c) { return a * b + c; }
inline float vsum(V a) { return a; }
#endif

// Returns flops done; 16 chains hide the FMA latency (4 cycles x 2 ports = 8 in flight minimum).
__attribute__((noinline)) double fma_chains(int64_t iters, float* sink) {
  V a = vset(0.999f), b = vset(1e-7f);
  V c0 = vset(0), c1 = vset(1), c2 = vset(2), c3 = vset(3), c4 = vset(4), c5 = vset(5),
    c6 = vset(6), c7 = vset(7), c8 = vset(8), c9 = vset(9), c10 = vset(10), c11 = vset(11),
    c12 = vset(12), c13 = vset(13), c14 = vset(14), c15 = vset(15);
  for (int64_t i = 0; i < iters; ++i) {
    c0 = vfma(c0, a, b); c1 = vfma(c1, a, b); c2 = vfma(c2, a, b); c3 = vfma(c3, a, b);
    c4 = vfma(c4, a, b); c5 = vfma(c5, a, b); c6 = vfma(c6, a, b); c7 = vfma(c7, a, b);
    c8 = vfma(c8, a, b); c9 = vfma(c9, a, b); c10 = vfma(c10, a, b); c11 = vfma(c11, a, b);
    c12 = vfma(c12, a, b); c13 = vfma(c13, a, b); c14 = vfma(c14, a, b); c15 = vfma(c15, a, b);
  }
  *sink = vsum(c0) + vsum(c1) + vsum(c2) + vsum(c3) + vsum(c4) + vsum(c5) + vsum(c6) +
          vsum(c7) + vsum(c8) + vsum(c9) + vsum(c10) + vsum(c11) + vsum(c12) + vsum(c13) +
          vsum(c14) + vsum(c15);
  return static_cast<double>(iters) * 16.0 * kLanes * 2.0;
}

double run(int threads, double seconds) {
  // Calibrate the iteration count on one thread, then run all threads on the same count.
  float sink = 0;
  int64_t iters = 1 << 16;
  for (;;) {
    auto t0 = std::chrono::steady_clock::now();
    fma_chains(iters, &sink);
    double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (dt > seconds / 4) {
      iters = static_cast<int64_t>(iters * seconds / dt);
      break;
    }
    iters *= 4;
  }
  std::vector<float> sinks(static_cast<size_t>(threads));
  tbb::task_arena arena(threads);
  double flops = 0;
  auto t0 = std::chrono::steady_clock::now();
  arena.execute([&] {
    tbb::parallel_for(0, threads, [&](int t) { fma_chains(iters, &sinks[static_cast<size_t>(t)]); },
                      tbb::simple_partitioner());
  });
  double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  flops = static_cast<double>(threads) * 16.0 * kLanes * 2.0 * static_cast<double>(iters);
  return flops / dt / 1e9;
}

}  // namespace

PeakResult measure_fma_peak(int threads, double seconds, int repeats) {
  PeakResult r;
  r.threads = threads;
  r.isa = kIsa;
  for (int i = 0; i < repeats; ++i) {
    r.gflops_1t = std::max(r.gflops_1t, run(1, seconds));
    r.gflops = std::max(r.gflops, threads > 1 ? run(threads, seconds) : r.gflops_1t);
  }
  return r;
}

}  // namespace evn
