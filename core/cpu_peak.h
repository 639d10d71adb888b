#pragma once
// Measures the machine's fp32 FMA peak: 16 independent vector FMA chains per thread.
namespace evn {

struct PeakResult {
  double gflops = 0;        // all threads together
  double gflops_1t = 0;     // one thread
  int threads = 0;
  const char* isa = "";     // "avx512", "avx2", "scalar"
};

// Runs for about `seconds` per measurement; returns the best of `repeats`.
PeakResult measure_fma_peak(int threads, double seconds = 0.2, int repeats = 3);

}  // namespace evn
