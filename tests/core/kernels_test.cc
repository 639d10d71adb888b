// Fast kernels against the naive references over swept shapes, adjoint identities, determinism.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <cstdlib>
#include <fstream>
#include <string>
#include <gtest/gtest.h>
#include <sys/resource.h>

#include "core/activation.h"
#include "core/batchnorm.h"
#include "core/bilinear.h"
#include "core/conv2d.h"
#include "core/depth_to_space.h"
#include "core/gemm.h"
#include "core/gemm_bf16.h"
#include "core/gemm_packed.h"
#include "core/im2col.h"
#include "core/normalize.h"
#include "core/pad.h"
#include "core/parallel.h"
#include "core/pool.h"
#include "core/reference/reference.h"
#include "core/relu_batchnorm.h"
#include "core/gemm_packed_bf16.h"
#include "core/softmax.h"
#include "tests/common/conv_cases.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {
using test::all_close;
using test::random_tensor;

using test::ConvCase;
using test::conv_cases;

// The block cache serves a repeated size from its free list; bounded, it never holds cached blocks
// beside a fresh allocation past the high-water mark of live blocks (RSS stays at what is live),
// and serves what it can of a miss from resident pages: a larger block cut to size, or cached
// blocks' pages moved into the new block (their contents travel with them: no copy, no zeroing).
TEST(TensorMemory, CacheReusesSizesAndBoundedNeverExceedsTheLivePeak) {
  release_tensor_memory_cache();
  set_block_cache_bounded(true);
  const size_t base = tensor_memory_stats().live_bytes;
  {
    Tensor a = Tensor::full({1 << 18}, 1.f);  // 1 MiB (the small class, under 2 MiB), then cached
  }
  EXPECT_GE(tensor_memory_stats().cached_bytes, size_t{1} << 20);
  reset_tensor_memory_peak();
  {
    Tensor b = Tensor::empty({(1 << 18) + 1024});  // another size: a miss, the cached 4 MiB moved in
    const TensorMemoryStats s = tensor_memory_stats();
    EXPECT_EQ(s.misses, 1u);
    EXPECT_EQ(s.moves, 1u);
    EXPECT_EQ(s.fresh_bytes, 4096u) << "only the page the cache could not cover is fresh";
    EXPECT_EQ(s.live_bytes - base, (size_t{1} << 20) + 4096);
    EXPECT_EQ(s.peak_live, s.live_bytes);
    EXPECT_EQ(s.cached_bytes, 0u) << "cached blocks beside a fresh one would raise RSS past the live peak";
    EXPECT_EQ(b[0], 1.f);
    EXPECT_EQ(b[(1 << 18) - 1], 1.f) << "the moved pages keep what was written to them";
    EXPECT_EQ(b[(1 << 18) + 1023], 0.f) << "the fresh page";
  }
  { Tensor c = Tensor::empty({(1 << 18) + 1024}); }  // the same size again: served from the cache
  EXPECT_EQ(tensor_memory_stats().misses, 1u);
  EXPECT_EQ(tensor_memory_stats().live_bytes, base);
  {
    // A smaller size: the cached block cut to it (resident pages, the tail kept cached), not a miss.
    Tensor e = Tensor::empty({1 << 17});
    for (int64_t i = 0; i < e.numel(); ++i) e[i] = 3.f;  // the kept part is writable
    const TensorMemoryStats s = tensor_memory_stats();
    EXPECT_EQ(s.misses, 1u);
    EXPECT_EQ(s.splits, 1u);
    EXPECT_EQ(s.cached_bytes, (size_t{512} << 10) + 4096);
    EXPECT_EQ(s.live_bytes - base, size_t{512} << 10);
  }
  {
    // Now two cached blocks (512 KiB + 4 KiB of tail, 512 KiB of e) and a request neither holds:
    // both move in, largest first, and only what they cannot cover is fresh.
    reset_tensor_memory_peak();
    Tensor f = Tensor::empty({(1 << 18) + 2048});
    const TensorMemoryStats s = tensor_memory_stats();
    EXPECT_EQ(s.misses, 1u);
    EXPECT_EQ(s.moves, 1u);
    EXPECT_EQ(s.fresh_bytes, 4096u);
    EXPECT_EQ(s.cached_bytes, 0u);
    EXPECT_EQ(f[(1 << 17) + 1024], 3.f) << "e's pages follow the tail's";
    EXPECT_EQ(f[(1 << 18) + 1023], 3.f);
    for (int64_t i = 0; i < f.numel(); ++i) f[i] = 4.f;  // every piece is writable
  }
  EXPECT_EQ(tensor_memory_stats().live_bytes, base);
  set_block_cache_bounded(false);
  { Tensor d = Tensor::empty({(1 << 18) + 4096}); }  // unbounded: the other size stays cached beside it
  EXPECT_GE(tensor_memory_stats().cached_bytes, (size_t{1} << 20) + (size_t{1} << 20));
}

// Huge blocks (2 MiB on) are cut and moved only at 2 MiB boundaries, so they stay on huge pages;
// a small request the small blocks cannot cover takes whole 2 MiB pages off a huge block's end.
// The VmFlags line of the mapping that holds address a (/proc/self/smaps), empty if none does.
std::string vm_flags_at(const void* a) {
  std::ifstream f("/proc/self/smaps");
  std::string line;
  bool inside = false;
  const auto p = reinterpret_cast<uintptr_t>(a);
  while (std::getline(f, line)) {
    uintptr_t lo = 0, hi = 0;
    if (std::sscanf(line.c_str(), "%lx-%lx ", &lo, &hi) == 2)  // a mapping's header line
      inside = p >= lo && p < hi;
    if (inside && line.rfind("VmFlags:", 0) == 0) return line;
  }
  return "";
}

// Before the test below: a process that advised its heap takes blocks under 2 MiB from malloc.
TEST(TensorMemory, BoundedHugeBlocksMoveWholeHugePages) {
  release_tensor_memory_cache();
  set_block_cache_bounded(true);
  const size_t base = tensor_memory_stats().live_bytes;
  constexpr int64_t kMiB = (1 << 20) / 4;  // floats per MiB
  {
    Tensor a = Tensor::full({16 * kMiB}, 1.f);
    Tensor b = Tensor::full({10 * kMiB}, 2.f);
  }
  reset_tensor_memory_peak();
  {
    // 1.5 MiB: no small block; 2 MiB off the end of the 16 MiB block, cut to 1.5 MiB (0.5 MiB stays cached).
    Tensor c = Tensor::empty({3 * kMiB / 2});
    const TensorMemoryStats s = tensor_memory_stats();
    EXPECT_EQ(s.misses, 0u);
    EXPECT_EQ(s.splits, 1u);
    EXPECT_EQ(s.cached_bytes, size_t{49} << 19);
    EXPECT_EQ(c[0], 1.f) << "the pages of a's end";
    {
      // 20 MiB: neither huge block (14 and 10 MiB) holds it; 14 MiB and then 6 of the 10 move in,
      // the other 4 MiB stay cached: no fresh page.
      Tensor d = Tensor::empty({20 * kMiB});
      const TensorMemoryStats t = tensor_memory_stats();
      EXPECT_EQ(t.misses, 1u);
      EXPECT_EQ(t.moves, 1u);
      EXPECT_EQ(t.fresh_bytes, 0u);
      EXPECT_EQ(t.cached_bytes, size_t{9} << 19);
      EXPECT_EQ(d[0], 1.f);
      EXPECT_EQ(d[14 * kMiB - 1], 1.f);
      EXPECT_EQ(d[14 * kMiB], 2.f);
      EXPECT_EQ(d[20 * kMiB - 1], 2.f);
      EXPECT_EQ(reinterpret_cast<uintptr_t>(d.data()) % (2 << 20), 0u);
      EXPECT_NE(vm_flags_at(d.data() + 14 * kMiB).find(" hg"), std::string::npos) << "moved pages stay huge";
    }
  }
  EXPECT_EQ(tensor_memory_stats().live_bytes, base);
  set_block_cache_bounded(false);
  release_tensor_memory_cache();
}

TEST(TensorMemory, MidSizeBlocksAndTheAdvisedHeapAreOnHugePages) {
  // Fresh pages cost a fault each; from 2 MiB on a block is 2 MiB-aligned and advised huge.
  release_tensor_memory_cache();
  Tensor t = Tensor::empty({3 << 18});  // 3 MiB
  EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data()) % (2 << 20), 0u);
  EXPECT_NE(vm_flags_at(t.data()).find(" hg"), std::string::npos) << vm_flags_at(t.data());
  prefer_huge_pages_for_heap(size_t{64} << 20);
  std::vector<float> v(size_t{5} << 20);  // 20 MiB from malloc: inside the advised heap
  EXPECT_NE(vm_flags_at(v.data() + v.size() / 2).find(" hg"), std::string::npos) << vm_flags_at(v.data());
}

// Blocks under the cache's 256 KiB come from aligned_alloc. Eight of 200 KiB, allocated and freed
// together round after round, leave glibc (by default) trimming the heap's top and faulting it in
// again: about 220 pages a round for good, as a training step's small tensors did every step. Kept
// resident, the heap settles within a few rounds and then faults nothing.
TEST(TensorMemory, KeptHeapServesFreedSmallBlocksWithoutFaults) {
  keep_heap_resident();
  auto round = [] {
    std::vector<void*> v;
    for (int i = 0; i < 8; ++i) {
      void* p = std::aligned_alloc(64, 200 << 10);  // as alloc_aligned serves a small tensor
      ASSERT_NE(p, nullptr);
      std::memset(p, 1, 200 << 10);
      v.push_back(p);
    }
    for (void* p : v) std::free(p);
  };
  auto minor_faults = [] {
    rusage u{};
    getrusage(RUSAGE_SELF, &u);
    return u.ru_minflt;
  };
  for (int r = 0; r < 8; ++r) round();  // the aligned blocks settle into place
  const long before = minor_faults();
  for (int r = 0; r < 10; ++r) round();
  EXPECT_LE(minor_faults() - before, 20) << "freed small blocks went back to the kernel and faulted in again";
}

TEST(Gemm, MatchesReferenceAllTransposes) {
  Rng rng(1);
  // (alpha, beta) = (1, 0) and (1, 1) take the packed micro-kernel, (2, 0.5) the Eigen path.
  for (auto [alpha, beta] : std::vector<std::pair<float, float>>{{2.f, 0.5f}, {1.f, 0.f}, {1.f, 1.f}})
  for (auto [M, N, K] : std::vector<std::tuple<int64_t, int64_t, int64_t>>{
           {1, 1, 1}, {7, 5, 3}, {64, 700, 153}, {65, 33, 256}, {130, 20, 17}, {3, 1100, 9}, {300, 50, 40}}) {
    for (int ta = 0; ta < 2; ++ta)
      for (int tb = 0; tb < 2; ++tb) {
        Tensor A = random_tensor<float>({M, K}, rng), B = random_tensor<float>({K, N}, rng);
        Tensor At({K, M}), Bt({N, K});
        for (int64_t i = 0; i < M; ++i)
          for (int64_t k = 0; k < K; ++k) At[k * M + i] = A[i * K + k];
        for (int64_t k = 0; k < K; ++k)
          for (int64_t j = 0; j < N; ++j) Bt[j * K + k] = B[k * N + j];
        Tensor want({M, N}), got = random_tensor<float>({M, N}, rng);
        Tensor c0 = got.clone();
        ref::gemm(M, N, K, A.data(), B.data(), want.data());
        for (int64_t i = 0; i < M * N; ++i) want[i] = alpha * want[i] + beta * c0[i];
        gemm(ta ? Trans::kYes : Trans::kNo, tb ? Trans::kYes : Trans::kNo, M, N, K, alpha,
             ta ? At.data() : A.data(), ta ? M : K, tb ? Bt.data() : B.data(), tb ? K : N, beta, got.data(), N);
        EXPECT_TRUE(all_close(got, want, 1e-4, 1e-4))
            << M << "x" << N << "x" << K << " ta=" << ta << " tb=" << tb << " alpha=" << alpha << " beta=" << beta;
      }
  }
}

TEST(Im2col, MatchesReferenceAndTilesAgree) {
  Rng rng(2);
  for (const auto& c : conv_cases()) {
    ConvShape s{c.C, c.H, c.W, c.K, c.K, c.S, c.S, c.P, c.P};
    if (c.H + 2 * c.P < c.K || c.W + 2 * c.P < c.K) continue;
    Tensor x = random_tensor<float>({c.C, c.H, c.W}, rng);
    Tensor want = ref::im2col(x, c.K, c.K, c.S, c.S, c.P, c.P);
    Tensor got({s.K(), s.P()});
    // Build it in ragged column tiles to exercise the tile boundaries.
    for (int64_t p0 = 0; p0 < s.P(); p0 += 7) {
      const int64_t p1 = std::min(s.P(), p0 + 7);
      Tensor tile({s.K(), p1 - p0});
      im2col(x.data(), s, p0, p1, tile.data(), p1 - p0);
      for (int64_t r = 0; r < s.K(); ++r)
        for (int64_t p = p0; p < p1; ++p) got[r * s.P() + p] = tile[r * (p1 - p0) + p - p0];
    }
    EXPECT_TRUE(all_close(got, want, 0, 0)) << "C=" << c.C << " H=" << c.H << " W=" << c.W << " K=" << c.K;
  }
}

TEST(Im2col, Col2imIsTheAdjoint) {
  Rng rng(3);
  for (const auto& c : conv_cases()) {
    ConvShape s{c.C, c.H, c.W, c.K, c.K, c.S, c.S, c.P, c.P};
    if (c.H + 2 * c.P < c.K || c.W + 2 * c.P < c.K) continue;
    TensorD x = random_tensor<double>({c.C, c.H, c.W}, rng), y = random_tensor<double>({s.K(), s.P()}, rng);
    TensorD ax({s.K(), s.P()}), aty({c.C, c.H, c.W});
    im2col(x.data(), s, 0, s.P(), ax.data(), s.P());
    col2im(y.data(), s, s.P(), aty.data());
    EXPECT_NEAR(test::dot(ax, y), test::dot(x, aty), 1e-10 * (1 + std::abs(test::dot(ax, y))));
  }
}

TEST(Conv2d, ForwardAndBackwardMatchReference) {
  Rng rng(4);
  for (const auto& c : conv_cases()) {
    if (c.H + 2 * c.P < c.K || c.W + 2 * c.P < c.K) continue;
    Tensor x = random_tensor<float>({c.N, c.C, c.H, c.W}, rng), w = random_tensor<float>({c.M, c.C, c.K, c.K}, rng);
    Tensor b = random_tensor<float>({c.M}, rng);
    Conv2dParams p{c.S, c.S, c.P, c.P};
    Tensor want = ref::conv2d(x, w, &b, c.S, c.S, c.P, c.P);
    Tensor y(want.shape());
    conv2d_forward(x, w, &b, p, y);
    const std::string tag = "N=" + std::to_string(c.N) + " C=" + std::to_string(c.C) + " H=" + std::to_string(c.H) +
                            " W=" + std::to_string(c.W) + " M=" + std::to_string(c.M) + " K=" + std::to_string(c.K) +
                            " S=" + std::to_string(c.S);
    EXPECT_TRUE(all_close(y, want, 1e-4, 1e-4)) << tag;
    Tensor dy = random_tensor<float>(want.shape(), rng);
    Tensor rdx, rdw, rdb;
    ref::conv2d_backward(x, w, dy, c.S, c.S, c.P, c.P, rdx, rdw, rdb);
    Tensor dx(x.shape()), dw(w.shape()), db({c.M});
    conv2d_backward_input(dy, w, p, dx);
    conv2d_backward_weight(x, dy, p, dw, &db);
    EXPECT_TRUE(all_close(dx, rdx, 1e-4, 1e-4)) << "dx " << tag;
    EXPECT_TRUE(all_close(dw, rdw, 1e-3, 1e-4)) << "dw " << tag;
    EXPECT_TRUE(all_close(db, rdb, 1e-3, 1e-4)) << "db " << tag;
  }
}

TEST(Conv2d, GradientsPassAdjointIdentity) {
  // <conv(x; w), dy> = <x, dX(dy)> = <w, dW(dy)>: exact to rounding in double.
  Rng rng(5);
  for (const auto& c : conv_cases()) {
    if (c.H + 2 * c.P < c.K || c.W + 2 * c.P < c.K) continue;
    TensorD x = random_tensor<double>({c.N, c.C, c.H, c.W}, rng), w = random_tensor<double>({c.M, c.C, c.K, c.K}, rng);
    Conv2dParams p{c.S, c.S, c.P, c.P};
    TensorD y(conv2d_output_shape(x.shape(), w.shape(), p));
    conv2d_forward<double>(x, w, nullptr, p, y);
    TensorD dy = random_tensor<double>(y.shape(), rng), dx(x.shape()), dw(w.shape());
    conv2d_backward_input(dy, w, p, dx);
    conv2d_backward_weight<double>(x, dy, p, dw, nullptr);
    const double lhs = test::dot(y, dy);
    EXPECT_NEAR(lhs, test::dot(x, dx), 1e-9 * (1 + std::abs(lhs)));
    EXPECT_NEAR(lhs, test::dot(w, dw), 1e-9 * (1 + std::abs(lhs)));
  }
}

TEST(Conv2d, ShapeErrorsNameTheOpAndShapes) {
  Tensor x({1, 16, 8, 8}), w({64, 17, 3, 3}), y({1, 64, 8, 8});
  try {
    conv2d_forward<float>(x, w, nullptr, Conv2dParams::same3x3(), y);
    FAIL() << "no throw";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("[conv2d_forward] input [1,16,8,8] has 16 channels, weight [64,17,3,3] expects 17"),
              std::string::npos) << e.what();
  }
}

TEST(Conv2d, BitIdenticalAcrossThreadCounts) {
  Rng rng(6);
  Tensor x = random_tensor<float>({2, 17, 40, 44}, rng), w = random_tensor<float>({64, 17, 3, 3}, rng);
  Tensor dy = random_tensor<float>({2, 64, 40, 44}, rng);
  auto run = [&](int t) {
    set_num_threads(t);
    Tensor y({2, 64, 40, 44}), dw(w.shape()), dx(x.shape());
    conv2d_forward<float>(x, w, nullptr, Conv2dParams::same3x3(), y);
    conv2d_backward_weight<float>(x, dy, Conv2dParams::same3x3(), dw, nullptr);
    conv2d_backward_input(dy, w, Conv2dParams::same3x3(), dx);
    return std::vector<Tensor>{y, dw, dx};
  };
  auto a = run(1), b = run(2), c = run(2);
  set_num_threads(0);
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_TRUE(all_close(a[k], b[k], 0, 0)) << "output " << k;
    EXPECT_TRUE(all_close(b[k], c[k], 0, 0)) << "output " << k;
  }
}

TEST(Activation, ReluAndBias) {
  Rng rng(7);
  Tensor x = random_tensor<float>({2, 3, 5, 7}, rng), y(x.shape());
  relu_forward(x, y);
  EXPECT_TRUE(all_close(y, ref::relu(x), 0, 0));
  Tensor dy = random_tensor<float>(x.shape(), rng), dx(x.shape());
  relu_backward(y, dy, dx);
  for (int64_t i = 0; i < x.numel(); ++i) EXPECT_EQ(dx[i], x[i] > 0 ? dy[i] : 0.f);
  Tensor b = random_tensor<float>({3}, rng), yb(x.shape()), db({3});
  bias_add_forward(x, b, yb);
  EXPECT_FLOAT_EQ(yb.at({1, 2, 4, 6}), x.at({1, 2, 4, 6}) + b[2]);
  bias_add_backward(dy, db);
  double s = 0;
  for (int64_t n = 0; n < 2; ++n)
    for (int64_t i = 0; i < 35; ++i) s += dy[(n * 3 + 1) * 35 + i];
  EXPECT_NEAR(db[1], s, 1e-5);
}

TEST(BatchNorm, TrainAndEvalMatchReference) {
  Rng rng(8);
  for (auto s : std::vector<Shape>{{1, 3, 4, 5}, {4, 17, 3, 3}, {2, 1, 1, 2}}) {
    Tensor x = random_tensor<float>(s, rng, -2, 3), g = random_tensor<float>({s[1]}, rng), b = random_tensor<float>({s[1]}, rng);
    Tensor rm = random_tensor<float>({s[1]}, rng), rv = random_tensor<float>({s[1]}, rng, 0.5, 2);
    Tensor rm2 = rm.clone(), rv2 = rv.clone();
    BatchNormParams p;
    Tensor want = ref::batchnorm2d_train(x, g, b, p.momentum, p.eps, rm2, rv2);
    Tensor y(s), mean({s[1]}), is({s[1]});
    batchnorm2d_train_forward(x, g, b, p, y, mean, is, &rm, &rv);
    EXPECT_TRUE(all_close(y, want, 1e-5, 1e-5));
    EXPECT_TRUE(all_close(rm, rm2, 1e-6, 1e-6));
    EXPECT_TRUE(all_close(rv, rv2, 1e-6, 1e-6));
    Tensor ye(s);
    batchnorm2d_eval_forward(x, g, b, rm, rv, p, ye);
    EXPECT_TRUE(all_close(ye, ref::batchnorm2d_eval(x, g, b, rm, rv, p.eps), 1e-5, 1e-5));
  }
}

// The pooled backward gives the bits of max-pool's backward followed by the unpooled one; its bf16
// output is that result rounded to nearest even. Odd sizes: the last row and column get no pooled
// gradient; 6x70 runs the vector body of the expansion.
TEST(ReluBatchNorm, PooledBackwardEqualsPoolThenBackward) {
  Rng rng(31);
  for (const Shape& s : {Shape{2, 3, 7, 9}, Shape{2, 3, 6, 70}})
  for (bool with_bias : {true, false}) {
    const Shape ps{s[0], s[1], s[2] / 2, s[3] / 2};
    Tensor r = random_tensor<float>(s, rng, -0.5, 1.5);
    for (int64_t i = 0; i < r.numel(); ++i) r[i] = std::max(r[i], 0.f);  // a ReLU output: zeros included
    Tensor g = random_tensor<float>(ps, rng), gamma = random_tensor<float>({3}, rng, 0.5, 1.5);
    Tensor mean = random_tensor<float>({3}, rng, 0.2, 0.6), invstd = random_tensor<float>({3}, rng, 0.8, 2);
    Tensor y(s);
    TensorT<uint8_t> am(ps);
    Tensor pooled(ps);
    maxpool2x2_forward(r, pooled, am);  // any argmax pattern will do: take r's
    Tensor dy(s), dz(s), dg({3}), db({3}), dbias({3});
    maxpool2x2_backward(g, am, dy);
    relu_batchnorm_train_backward(r, dy, gamma, mean, invstd, dz, dg, db, with_bias ? &dbias : nullptr);
    Tensor dz2(s), dg2({3}), db2({3}), dbias2({3});
    relu_batchnorm_pool_train_backward(r, g, am, gamma, mean, invstd, dz2, dg2, db2, with_bias ? &dbias2 : nullptr);
    EXPECT_TRUE(all_close(dz2, dz, 0, 0));  // same terms in the same order
    EXPECT_TRUE(all_close(dg2, dg, 0, 0));
    EXPECT_TRUE(all_close(db2, db, 0, 0));
    if (with_bias) {
      EXPECT_TRUE(all_close(dbias2, dbias, 0, 0));
    }
    TensorT<uint16_t> rh(s), dzh(s);
    for (int64_t i = 0; i < r.numel(); ++i) rh[i] = float_to_bf16(r[i]);
    Tensor dz3(s);
    relu_batchnorm_pool_train_backward(rh, g, am, gamma, mean, invstd, dzh, dg2, db2, static_cast<Tensor*>(nullptr));
    Tensor rr(s);
    for (int64_t i = 0; i < r.numel(); ++i) rr[i] = bf16_to_float(rh[i]);
    relu_batchnorm_pool_train_backward(rr, g, am, gamma, mean, invstd, dz3, dg, db, static_cast<Tensor*>(nullptr));
    for (int64_t i = 0; i < r.numel(); ++i) ASSERT_EQ(dzh[i], float_to_bf16(dz3[i])) << "index " << i;
  }
}

// The forward's pooled output (no full-resolution y stored) is max-pool of the y it would write,
// bit for bit, argmax included; sizes with a vector body and odd remainders.
TEST(BatchNorm, PooledForwardEqualsForwardThenPool) {
  Rng rng(37);
  for (const Shape& s : {Shape{2, 3, 7, 9}, Shape{1, 4, 6, 70}}) {
    const Shape ps{s[0], s[1], s[2] / 2, s[3] / 2};
    Tensor x = random_tensor<float>(s, rng), g = random_tensor<float>({s[1]}, rng, -1.5, 1.5);
    Tensor b = random_tensor<float>({s[1]}, rng), y(s), mean({s[1]}), is({s[1]});
    Tensor* no = nullptr;
    batchnorm2d_train_forward(x, g, b, BatchNormParams{}, y, mean, is, no, no);
    Tensor want(ps), got(ps), none, mean2({s[1]}), is2({s[1]});
    TensorT<uint8_t> want_am(ps), got_am(ps);
    maxpool2x2_forward(y, want, want_am);
    batchnorm2d_train_forward(x, g, b, BatchNormParams{}, none, mean2, is2, no, no, static_cast<TensorT<uint16_t>*>(nullptr), no, no, &got, &got_am);
    EXPECT_TRUE(all_close(got, want, 0, 0)) << shape_str(s);
    for (int64_t i = 0; i < got_am.numel(); ++i) ASSERT_EQ(got_am[i], want_am[i]) << shape_str(s) << " window " << i;
  }
  Tensor x({1, 1, 4, 4}), g({1}), b({1}), mean({1}), is({1}), none, pooled({1, 1, 2, 2});
  Tensor* no = nullptr;
  EXPECT_THROW(batchnorm2d_train_forward(x, g, b, BatchNormParams{}, none, mean, is, no, no, static_cast<TensorT<uint16_t>*>(nullptr), no, no, &pooled,
                                         static_cast<TensorT<uint8_t>*>(nullptr)),
               Error);
}

// A BatchNorm output recomputed from its input and the affine the forward reported: bit for bit.
TEST(ReluBatchNorm, AffineRecomputesTheBatchNormOutputExactly) {
  Rng rng(32);
  const Shape s{3, 5, 6, 7};
  Tensor x = random_tensor<float>(s, rng, -2, 3), g = random_tensor<float>({5}, rng), b = random_tensor<float>({5}, rng);
  Tensor y(s), mean({5}), is({5}), scale({5}), shift({5});
  Tensor* no = nullptr;
  batchnorm2d_train_forward(x, g, b, BatchNormParams{}, y, mean, is, no, no, nullptr, &scale, &shift);
  Tensor z(s);
  affine_channels(x.data(), 3, 5, 42, scale.data(), shift.data(), z.data());
  EXPECT_TRUE(all_close(z, y, 0, 0));
  for (int64_t c = 0; c < 5; ++c) EXPECT_NEAR(scale[c], g[c] * is[c], 1e-6);
  Tensor none, mean2({5}), is2({5});  // statistics only: no output written
  batchnorm2d_train_forward(x, g, b, BatchNormParams{}, none, mean2, is2, no, no);
  EXPECT_TRUE(all_close(mean2, mean, 0, 0));
  EXPECT_TRUE(all_close(is2, is, 0, 0));
}

TEST(Pool, MaxPoolMatchesReferenceAndRoutesGradient) {
  Rng rng(9);
  Tensor x = random_tensor<float>({2, 3, 7, 9}, rng);  // odd sizes: floor
  Tensor y({2, 3, 3, 4});
  TensorT<uint8_t> am({2, 3, 3, 4});
  maxpool2x2_forward(x, y, am);
  EXPECT_TRUE(all_close(y, ref::maxpool2x2(x), 0, 0));
  Tensor dy = random_tensor<float>(y.shape(), rng), dx(x.shape());
  maxpool2x2_backward(dy, am, dx);
  // Each window's gradient lands on the window's maximum (distinct random values: no ties).
  for (int64_t nc = 0; nc < 6; ++nc)
    for (int64_t oh = 0; oh < 3; ++oh)
      for (int64_t ow = 0; ow < 4; ++ow) {
        int64_t best = -1;
        for (int64_t k = 0; k < 4; ++k) {
          const int64_t i = (nc * 7 + 2 * oh + k / 2) * 9 + 2 * ow + k % 2;
          if (best < 0 || x[i] > x[best]) best = i;
        }
        EXPECT_EQ(dx[best], dy[(nc * 3 + oh) * 4 + ow]) << nc << " " << oh << " " << ow;
      }
  double sdx = 0, sdy = 0;
  for (int64_t i = 0; i < dx.numel(); ++i) sdx += dx[i];
  for (int64_t i = 0; i < dy.numel(); ++i) sdy += dy[i];
  EXPECT_NEAR(sdx, sdy, 1e-4);
  EXPECT_EQ(dx.at({0, 0, 6, 8}), 0.f);  // the dropped last row/column gets nothing
  // Ties keep the first element of the window.
  Tensor t({1, 1, 2, 2});
  Tensor ty({1, 1, 1, 1});
  TensorT<uint8_t> ta({1, 1, 1, 1});
  maxpool2x2_forward(t, ty, ta);
  EXPECT_EQ(ta[0], 0);
}

// Wide rows run the vector body (16 windows at a time) and its scalar tail; values from {-1, 0, 1}
// make ties common, so the first-maximum rule is checked in every lane. The backward is checked
// element by element: the gradient at the argmax, exact zeros (+0) everywhere else.
TEST(Pool, MaxPoolVectorBodyMatchesReferenceWithTies) {
  Rng rng(19);
  for (const Shape& s : {Shape{2, 3, 6, 70}, Shape{1, 2, 5, 33}, Shape{1, 1, 4, 32}, Shape{1, 1, 3, 31}}) {
    Tensor x(s);
    for (int64_t i = 0; i < x.numel(); ++i) x[i] = static_cast<float>(static_cast<int>(rng.below(3)) - 1);
    const Shape ys{s[0], s[1], s[2] / 2, s[3] / 2};
    Tensor y(ys), dy = random_tensor<float>(ys, rng), dx(s);
    TensorT<uint8_t> am(ys);
    maxpool2x2_forward(x, y, am);
    EXPECT_TRUE(all_close(y, ref::maxpool2x2(x), 0, 0)) << shape_str(s);
    const TensorT<uint8_t> want = ref::maxpool2x2_argmax(x);
    for (int64_t i = 0; i < am.numel(); ++i) ASSERT_EQ(am[i], want[i]) << shape_str(s) << " window " << i;
    dy[0] = -0.f;  // routed as 0 + dy: +0, as accumulating into a zeroed map gives
    for (int64_t i = 0; i < dx.numel(); ++i) dx[i] = 7.f;  // overwritten everywhere
    maxpool2x2_backward(dy, am, dx);
    const int64_t H = s[2], W = s[3], OH = H / 2, OW = W / 2;
    for (int64_t nc = 0; nc < s[0] * s[1]; ++nc)
      for (int64_t h = 0; h < H; ++h)
        for (int64_t w = 0; w < W; ++w) {
          float want_g = 0.f;
          if (h / 2 < OH && w / 2 < OW) {
            const int64_t o = (nc * OH + h / 2) * OW + w / 2;
            if (am[o] == 2 * (h % 2) + w % 2) want_g = 0.f + dy[o];
          }
          const float got = dx[(nc * H + h) * W + w];
          ASSERT_EQ(std::signbit(got), std::signbit(want_g)) << shape_str(s) << " " << nc << " " << h << " " << w;
          ASSERT_EQ(got, want_g) << shape_str(s) << " " << nc << " " << h << " " << w;
        }
  }
}

TEST(Softmax, MatchesReference) {
  Rng rng(10);
  Tensor x = random_tensor<float>({2, 65, 3, 100}, rng, -5, 5), y(x.shape()), ly(x.shape());
  softmax_channels_forward(x, y);
  log_softmax_channels_forward(x, ly);
  EXPECT_TRUE(all_close(y, ref::softmax_channels(x, false), 1e-6, 1e-5));
  EXPECT_TRUE(all_close(ly, ref::softmax_channels(x, true), 1e-5, 1e-5));
}

TEST(DepthToSpace, MatchesReferenceAndInverts) {
  Rng rng(11);
  Tensor x = random_tensor<float>({2, 128, 3, 5}, rng), y({2, 2, 24, 40}), back(x.shape());
  depth_to_space(x, 8, y);
  EXPECT_TRUE(all_close(y, ref::depth_to_space(x, 8), 0, 0));
  space_to_depth(y, 8, back);
  EXPECT_TRUE(all_close(back, x, 0, 0));
  // SuperPoint's cell layout: channel 8*dy + dx lands at pixel (8i + dy, 8j + dx).
  EXPECT_EQ(y.at({1, 1, 8 * 2 + 3, 8 * 4 + 5}), x.at({1, 64 + 8 * 3 + 5, 2, 4}));
}

TEST(Normalize, L2MatchesReference) {
  Rng rng(12);
  Tensor x = random_tensor<float>({2, 256, 3, 4}, rng), y(x.shape()), n({2, 1, 3, 4});
  for (int64_t c = 0; c < 256; ++c) x[(0 * 256 + c) * 12 + 5] = 0;  // a zero vector stays zero
  l2_normalize_channels_forward(x, 1e-12, y, n);
  EXPECT_TRUE(all_close(y, ref::l2_normalize_channels(x, 1e-12), 1e-6, 1e-5));
  EXPECT_EQ(y[5], 0.f);
}

TEST(Bilinear, MatchesReferenceAndAdjoint) {
  Rng rng(13);
  TensorD map = random_tensor<double>({17, 6, 9}, rng);
  TensorD pts({40, 2});
  for (int64_t i = 0; i < 40; ++i) {
    pts[2 * i] = rng.uniform(-1.5, 9.5);  // includes points off the map
    pts[2 * i + 1] = rng.uniform(-1.5, 6.5);
  }
  pts[0] = 3; pts[1] = 2;  // exact cell centre
  TensorD out({40, 17});
  bilinear_sample(map, pts, out);
  EXPECT_TRUE(all_close(out, ref::bilinear_sample(map, pts), 1e-12, 1e-12));
  EXPECT_DOUBLE_EQ(out[5], map[(5 * 6 + 2) * 9 + 3]);
  TensorD dout = random_tensor<double>({40, 17}, rng), dmap(map.shape());
  bilinear_sample_adjoint(dout, pts, dmap);
  EXPECT_NEAR(test::dot(out, dout), test::dot(map, dmap), 1e-10);
  TensorD bad({1, 2});
  bad[0] = std::nan("");
  TensorD o1({1, 17});
  EXPECT_THROW(bilinear_sample(map, bad, o1), Error);
}

TEST(Pad, ReplicateAndZeroMatchReferenceAndAdjoint) {
  Rng rng(14);
  const Padding p = pad_to_multiple(260, 346, 8);
  EXPECT_EQ(p.top, 2);
  EXPECT_EQ(p.bottom, 2);
  EXPECT_EQ(p.left, 3);
  EXPECT_EQ(p.right, 3);
  const Padding q{1, 2, 3, 0};
  for (PadMode m : {PadMode::kReplicate, PadMode::kZero}) {
    TensorD x = random_tensor<double>({2, 3, 4, 5}, rng), y({2, 3, 7, 8});
    pad2d_forward(x, q, m, y);
    EXPECT_TRUE(all_close(y, ref::pad2d(x, q, m), 0, 0));
    TensorD dy = random_tensor<double>(y.shape(), rng), dx(x.shape());
    pad2d_backward(dy, q, m, dx);
    EXPECT_NEAR(test::dot(y, dy), test::dot(x, dx), 1e-10);
  }
}

}  // namespace
}  // namespace evn

namespace evn {
namespace {
TEST(GemmPacked, MatchesReferenceWithTailsTransposesBiasAndAccumulate) {
  if (!packed_gemm_available()) GTEST_SKIP() << "portable build: no AVX-512 micro-kernel compiled in";
  Rng rng(21);
  // M around the 8-row panel, N around the 48-column panel, K from 1 to a few hundred.
  for (int64_t M : {1, 7, 8, 9, 65})
    for (int64_t N : {1, 47, 48, 49, 100})
      for (int64_t K : {1, 17, 153})
        for (int t = 0; t < 4; ++t) {
          const bool ta = t & 1, tb = t & 2, acc = (M + N + K) % 2;
          Tensor A = test::random_tensor<float>({M, K}, rng), B = test::random_tensor<float>({K, N}, rng);
          Tensor bias = test::random_tensor<float>({M}, rng), C = test::random_tensor<float>({M, N}, rng);
          Tensor want({M, N});
          ref::gemm(M, N, K, A.data(), B.data(), want.data());
          for (int64_t i = 0; i < M; ++i)
            for (int64_t j = 0; j < N; ++j) want[i * N + j] += bias[i] + (acc ? C[i * N + j] : 0.f);
          // Stored transposed where asked, with a padded leading dimension.
          Tensor As({ta ? K : M, (ta ? M : K) + 3}), Bs({tb ? N : K, (tb ? K : N) + 5});
          for (int64_t i = 0; i < M; ++i)
            for (int64_t k = 0; k < K; ++k) (ta ? As[k * (M + 3) + i] : As[i * (K + 3) + k]) = A[i * K + k];
          for (int64_t k = 0; k < K; ++k)
            for (int64_t j = 0; j < N; ++j) (tb ? Bs[j * (K + 5) + k] : Bs[k * (N + 5) + j]) = B[k * N + j];
          std::vector<float> ap(packed_a_floats(M, K)), bp(packed_b_floats(K, N));
          pack_a(ta ? Trans::kYes : Trans::kNo, M, K, As.data(), As.dim(1), ap.data());
          pack_b(tb ? Trans::kYes : Trans::kNo, K, N, Bs.data(), Bs.dim(1), bp.data());
          gemm_packed(M, N, K, ap.data(), bp.data(), C.data(), N, bias.data(), acc);
          EXPECT_TRUE(test::all_close(C, want, 1e-4, 1e-4)) << M << "x" << N << "x" << K << " t=" << t;
        }
}
}  // namespace
}  // namespace evn

namespace evn {
namespace {
TEST(GemmBf16, MatchesReferenceWithinBf16Rounding) {
  Rng rng(22);
  for (int64_t M : {1, 9, 64}) for (int64_t N : {1, 47, 100}) for (int64_t K : {1, 31, 33, 256}) {
    Tensor A = test::random_tensor<float>({M, K}, rng), B = test::random_tensor<float>({N, K}, rng);
    Tensor C({M, N}), want({M, N});
    gemm_bf16_nt(M, N, K, A.data(), K, B.data(), K, C.data(), N);
    for (int64_t i = 0; i < M; ++i)
      for (int64_t j = 0; j < N; ++j) {
        double s = 0, sa = 0;
        for (int64_t k = 0; k < K; ++k) {
          s += double(A[i * K + k]) * B[j * K + k];
          sa += std::abs(double(A[i * K + k]) * B[j * K + k]);
        }
        want[i * N + j] = static_cast<float>(s);
        // Each product carries at most ~2 * 2^-8 relative input rounding.
        EXPECT_NEAR(C[i * N + j], s, 8e-3 * sa + 1e-6) << M << "x" << N << "x" << K;
      }
    if (!bf16_gemm_available()) EXPECT_TRUE(test::all_close(C, want, 1e-4, 1e-4));  // fp32 fallback
  }
}
}  // namespace
}  // namespace evn
