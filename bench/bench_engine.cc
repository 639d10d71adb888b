// Engine benchmarks on the real shapes of our models (PERF.md), reporting GFLOP/s and % of the
// measured fp32 FMA peak. Run: build/bench/bench_engine --benchmark_repetitions=3
#include <benchmark/benchmark.h>

#include "autograd/ops.h"
#include "core/conv2d.h"
#include "core/conv_inference.h"
#include "core/winograd.h"
#include "core/winograd_c16.h"
#include "core/cpu_peak.h"
#include "core/gemm.h"
#include "core/parallel.h"
#include "nn/event_branch.h"
#include "train/synthetic_step.h"

namespace {
using namespace evn;

double g_peak = 0;
double peak() {
  if (g_peak == 0) g_peak = measure_fma_peak(num_threads(), 0.2, 3).gflops;
  return g_peak;
}

void report(benchmark::State& st, double flops_per_iter) {
  st.counters["GFLOPs"] = benchmark::Counter(flops_per_iter * 1e-9 * st.iterations(), benchmark::Counter::kIsRate);
  st.counters["peak_GFLOPs"] = peak();
}

Tensor rnd(const Shape& s, uint64_t seed) {
  Rng r(seed);
  Tensor t = Tensor::empty(s);
  for (int64_t i = 0; i < t.numel(); ++i) t[i] = static_cast<float>(r.uniform(-1, 1));
  return t;
}

void BM_FmaPeak(benchmark::State& st) {
  PeakResult r;
  for (auto _ : st) r = measure_fma_peak(static_cast<int>(st.range(0)), 0.2, 1);
  st.counters["GFLOPs"] = r.gflops;
}
BENCHMARK(BM_FmaPeak)->ArgNames({"threads"})->Arg(1)->Arg(2)->Iterations(3)->Unit(benchmark::kMillisecond);

// C[M,N] = A[M,K] B[K,N] at the conv shapes of the event branch and SuperPoint (M = out channels,
// K = in*9, N = pixels).
void BM_Gemm(benchmark::State& st) {
  const int64_t M = st.range(0), K = st.range(1), N = st.range(2);
  Tensor A = rnd({M, K}, 1), B = rnd({K, N}, 2), C({M, N});
  for (auto _ : st) {
    gemm(Trans::kNo, Trans::kNo, M, N, K, 1.f, A.data(), K, B.data(), N, 0.f, C.data(), N);
    benchmark::DoNotOptimize(C.data());
  }
  report(st, 2.0 * M * N * K);
}
BENCHMARK(BM_Gemm)->ArgNames({"M", "K", "N"})
    ->Args({1024, 1024, 1024})->Args({64, 153, 65536})->Args({64, 576, 65536})->Args({64, 9, 65536})
    ->Args({128, 576, 16384})->Args({128, 1152, 4096})->Args({256, 1152, 1024})->Args({65, 256, 1024})
    ->Args({256, 256, 1024})->Args({1024, 256, 1024})->Args({4096, 256, 4096})->Unit(benchmark::kMillisecond)->UseRealTime();

struct ConvLayer {
  int64_t cin, cout, k;
};
// The event branch's convolutions by resolution level (0 = full, 3 = 1/8).
const ConvLayer kLayers[] = {{17, 64, 3}, {64, 64, 3}, {64, 128, 3}, {128, 128, 3}, {128, 256, 3}, {256, 65, 1}, {256, 256, 1}};
const int kLevel[] = {0, 0, 2, 2, 3, 3, 3};

// mode 0 forward, 1 backward-input, 2 backward-weight; bf16 0 fp32, 1 bf16 operands (fp32 accumulation;
// report it against twice the fp32 peak, the VDPBF16PS rate)
void BM_Conv(benchmark::State& st) {
  const ConvLayer L = kLayers[st.range(0)];
  const int64_t div = int64_t{1} << kLevel[st.range(0)];
  const int64_t H = st.range(1) / div, W = st.range(2) / div, mode = st.range(3);
  const Precision prec = st.range(4) ? Precision::kBf16 : Precision::kFp32;
  Conv2dParams p{1, 1, L.k / 2, L.k / 2};
  Tensor x = rnd({1, L.cin, H, W}, 1), w = rnd({L.cout, L.cin, L.k, L.k}, 2), b = rnd({L.cout}, 3);
  Tensor y({1, L.cout, H, W}), dx(x.shape()), dw(w.shape()), db({L.cout});
  for (auto _ : st) {
    if (mode == 0) conv2d_forward(x, w, &b, p, y, prec);
    else if (mode == 1) conv2d_backward_input(y, w, p, dx, prec);
    else conv2d_backward_weight(x, y, p, dw, &db, prec);
  }
  report(st, conv2d_flops(x.shape(), w.shape(), p));
}
BENCHMARK(BM_Conv)->ArgNames({"layer", "H", "W", "mode", "bf16"})
    ->ArgsProduct({{0, 1, 2, 3, 4, 5, 6}, {256}, {256}, {0, 1, 2}, {0, 1}})
    ->ArgsProduct({{0, 1, 2, 3, 4, 5, 6}, {264}, {352}, {0, 1, 2}, {0, 1}})  // 260x346 padded to 8
    ->Unit(benchmark::kMillisecond)->UseRealTime();

// The inference convolution (core/conv_inference.h: fused epilogue, prepacked weights), direct
// im2col + GEMM (winograd 0) against Winograd F(2x2, 3x3) (1), at SuperPoint's and the event
// branch's 3x3 shapes; GFLOP/s count the direct convolution's FLOPs, so Winograd can pass the peak.
void BM_InferenceConv(benchmark::State& st) {
  const int64_t C = st.range(0), M = st.range(1), H = st.range(2), W = st.range(3);
  Tensor x = rnd({C, H, W}, 1), w = rnd({M, C, 3, 3}, 2), b = rnd({M}, 3), y({M, H, W});
  ConvEpilogue ep;
  ep.relu = true;
  InferenceConv cv(w, b, ep);
  cv.set_winograd(st.range(4) != 0);
  if (st.range(4) && !cv.uses_winograd()) {
    st.SkipWithError("Winograd not available for this layer or build");
    return;
  }
  for (auto _ : st) {
    cv.forward(x.data(), H, W, y.data());
    benchmark::DoNotOptimize(y.data());
  }
  report(st, cv.flops(H, W));
}
BENCHMARK(BM_InferenceConv)->ArgNames({"C", "M", "H", "W", "winograd"})
    ->ArgsProduct({{64}, {64}, {480}, {640}, {0, 1}})     // SuperPoint conv1b at 480x640
    ->ArgsProduct({{64}, {128}, {120}, {160}, {0, 1}})    // conv3a
    ->ArgsProduct({{128}, {128}, {60}, {80}, {0, 1}})     // conv4a
    ->ArgsProduct({{128}, {256}, {33}, {44}, {0, 1}})     // event heads at 264x352
    ->ArgsProduct({{17}, {64}, {480}, {640}, {0, 1}})     // event conv1a at 480x640
    ->Unit(benchmark::kMillisecond)->UseRealTime();

// Winograd F(4x4, 3x3) (core/winograd.h: 4x fewer multiplications, more rounding; the bf16 SuperPoint's
// conv1b until it moved to bf16 Winograd, 2026-12-25); the same shapes and FLOP count as above.
void BM_Winograd4Conv(benchmark::State& st) {
  const int64_t C = st.range(0), M = st.range(1), H = st.range(2), W = st.range(3);
  Tensor x = rnd({C, H, W}, 1), w = rnd({M, C, 3, 3}, 2), b = rnd({M}, 3), y({M, H, W});
  const Winograd4Weights u = winograd4_weights(w.data(), M, C);
  OutputStage ep;
  ep.bias = b.data();
  ep.relu = true;
  for (auto _ : st) {
    winograd4_conv3x3_rows(u, x.data(), H, W, 0, H, ep, y.data());
    benchmark::DoNotOptimize(y.data());
  }
  report(st, 2.0 * M * C * 9 * H * W);
}
BENCHMARK(BM_Winograd4Conv)->ArgNames({"C", "M", "H", "W"})
    ->Args({64, 64, 480, 640})->Args({64, 64, 32, 640})->Args({64, 128, 120, 160})->Args({128, 128, 60, 80})
    ->Args({17, 64, 480, 640})  // event conv1a
    ->Unit(benchmark::kMillisecond)->UseRealTime();

// The bf16 3x3 convolution two ways, per image with weights packed beforehand: the direct kernel on
// NCHW (core/conv3x3_bf16.h, what training and bf16 inference run; algo 0) against Winograd F(2x2)
// in bf16 on the channel-blocked c16 layout (core/winograd_c16.h; algo 1: c16 in and out; algo 2: NCHW
// in and out, packed to c16 and back inside the kernel), at the event branch's
// shapes (training at 256x256: conv1b, conv2, conv3a/b, conv4, heads' 3x3). GFLOP/s count the direct
// FLOPs; report them against twice the fp32 peak (the VDPBF16PS rate).
void BM_Conv3x3Bf16(benchmark::State& st) {
  const int64_t C = st.range(0), M = st.range(1), H = st.range(2), W = st.range(3);
  Tensor x = rnd({C, H, W}, 1), w = rnd({M, C, 3, 3}, 2), b = rnd({M}, 3), y({M, H, W});
  const ConvShape s{C, H, W, 3, 3, 1, 1, 1, 1};
  if (st.range(4) == 0) {
    if (!conv3x3_direct_bf16_supported(s)) return st.SkipWithError("direct bf16 kernel not available");
    const std::vector<uint32_t> wp = pack_conv3x3_weights_bf16(w.data(), M, C);
    for (auto _ : st) {
      conv3x3_direct_bf16(x.data(), s, wp, M, b.data(), true, y.data());
      benchmark::DoNotOptimize(y.data());
    }
  } else {
    if (!winograd_c16_available()) return st.SkipWithError("built without AVX512_BF16");
    const WinogradC16Weights u = winograd_c16_weights(w.data(), M, C);
    Tensor x16({C / 16, H, W, 16});
    nchw_to_c16(x.data(), C, H, W, x16.data());
    OutputStage ep;
    ep.bias = b.data();
    ep.relu = true;
    for (auto _ : st) {
      if (st.range(4) == 1) winograd_c16_conv3x3(u, x16.data(), H, W, b.data(), true, y.data());
      else winograd_c16_conv3x3_nchw(u, x.data(), H, W, ep, y.data());
      benchmark::DoNotOptimize(y.data());
    }
  }
  report(st, 2.0 * M * C * 9 * H * W);
}
BENCHMARK(BM_Conv3x3Bf16)->ArgNames({"C", "M", "H", "W", "algo"})
    ->ArgsProduct({{64}, {64}, {256}, {256}, {0, 1, 2}})
    ->ArgsProduct({{64}, {64}, {128}, {128}, {0, 1, 2}})
    ->ArgsProduct({{64}, {128}, {64}, {64}, {0, 1, 2}})
    ->ArgsProduct({{128}, {128}, {64}, {64}, {0, 1, 2}})
    ->ArgsProduct({{128}, {128}, {32}, {32}, {0, 1, 2}})
    ->ArgsProduct({{128}, {256}, {32}, {32}, {0, 1, 2}})
    ->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_EventBranchForward(benchmark::State& st) {
  const int64_t B = st.range(0), H = st.range(1), W = st.range(2);
  Rng rng(0);
  nn::EventBranch m(nn::EventBranchOptions{}, rng);
  m.eval();
  Tensor x = rnd({B, 17, H, W}, 1);
  ag::NoGradGuard ng;
  for (auto _ : st) benchmark::DoNotOptimize(m.forward_all(ag::Var(x)).logits.value().data());
  report(st, m.forward_flops(B, H, W));
}
BENCHMARK(BM_EventBranchForward)->ArgNames({"batch", "H", "W"})
    ->Args({1, 256, 256})->Args({1, 264, 352})->Args({8, 256, 256})
    ->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_EventBranchTrainStep(benchmark::State& st) {
  train::SyntheticStepOptions o;
  o.batch = st.range(0);
  o.height = st.range(1);
  o.width = st.range(2);
  o.precision = st.range(3) ? Precision::kBf16 : Precision::kFp32;
  train::SyntheticStep s(o);
  s.step();
  for (auto _ : st) benchmark::DoNotOptimize(s.step());
  report(st, s.train_gflop() * 1e9);
}
BENCHMARK(BM_EventBranchTrainStep)->ArgNames({"batch", "H", "W", "bf16"})
    ->ArgsProduct({{1}, {256}, {256}, {0, 1}})->ArgsProduct({{8}, {256}, {256}, {0, 1}})
    ->ArgsProduct({{32}, {256}, {256}, {0, 1}})->ArgsProduct({{8}, {264}, {352}, {0, 1}})
    ->Iterations(2)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

int main(int argc, char** argv) {
  set_num_threads(0);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
