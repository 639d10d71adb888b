// core/dist: run plainly (one rank) and under `mpirun -n 2`, `-n 3` and `-n 5` (ctest dist.*). Every
// rank fills known values, so each can compute the exact sum and the stated summation order.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <ios>
#include <vector>

#include "core/dist.h"
#include "core/error.h"

namespace evn {
namespace {

// One compiled body (noinline): GCC contracts a * b + c into an fma where it inlines, so copies
// could differ in the last bit.
[[gnu::noinline]] float value(int rank, size_t i) { return static_cast<float>(std::sin(0.37 * static_cast<double>(i) + 1.3 * rank) * (1 + rank)); }

std::vector<float> filled(size_t n) {
  std::vector<float> v(n);
  for (size_t i = 0; i < n; ++i) v[i] = value(dist::rank(), i);
  return v;
}

// Element i lies in chunk c = the c with n c / R <= i < n (c + 1) / R; it is summed from rank c round the ring.
float ring_order_sum(size_t n, size_t i) {
  const int R = dist::size();
  int c = 0;
  while (static_cast<size_t>(static_cast<unsigned __int128>(n) * static_cast<unsigned>(c + 1) / static_cast<unsigned>(R)) <= i) ++c;
  float s = value(c, i);
  for (int k = 1; k < R; ++k) s = s + value((c + k) % R, i);
  return s;
}

// Recursive doubling: ranks p + j fold into j (p the largest power of two <= R), then pairs r, r ^ m
// add (lower rank's sum) + (upper rank's sum) at m = 1, 2, 4, ...
float tree_order_sum(size_t i) {
  const int R = dist::size();
  int p = 1;
  while (p * 2 <= R) p *= 2;
  std::vector<float> s(static_cast<size_t>(R));
  for (int r = 0; r < R; ++r) s[static_cast<size_t>(r)] = value(r, i);
  for (int j = 0; j + p < R; ++j) s[static_cast<size_t>(j)] = s[static_cast<size_t>(j)] + s[static_cast<size_t>(j + p)];
  for (int m = 1; m < p; m *= 2)
    for (int r = 0; r < p; ++r)
      if ((r & m) == 0) s[static_cast<size_t>(r)] = s[static_cast<size_t>(r | m)] = s[static_cast<size_t>(r)] + s[static_cast<size_t>(r | m)];
  return s[0];
}

float stated_order_sum(size_t n, size_t i) {
  return n * sizeof(float) <= dist::kTreeAllreduceBytes ? tree_order_sum(i) : ring_order_sum(n, i);
}

TEST(Dist, AllreduceFollowsTheStatedOrderAndAgreesWithTheExactSum) {
  // Small buffers go by recursive doubling, large ones by the ring (4096 floats: the last tree size).
  for (size_t n : {size_t{0}, size_t{1}, size_t{2}, size_t{7}, size_t{1003}, size_t{4096}, size_t{4097}, size_t{65536}}) {
    std::vector<float> v = filled(n);
    dist::allreduce_sum(v.data(), n);
    const int R = dist::size();
    for (size_t i = 0; i < n; ++i) {
      double exact = 0, mag = 0;
      for (int r = 0; r < R; ++r) exact += value(r, i), mag += std::abs(value(r, i));
      ASSERT_EQ(v[i], stated_order_sum(n, i)) << "n " << n << " element " << i << " on " << dist::describe() << ": "
                                              << std::hexfloat << v[i] << " vs " << stated_order_sum(n, i);
      // Either order sums R terms in R - 1 additions, each term through at most R - 1 of them:
      // |error| <= gamma_{R-1} sum |terms| (gamma_0 = 0: R = 1 is exact).
      const double u = std::ldexp(1.0, -24) * (R - 1);
      ASSERT_LE(std::abs(v[i] - exact), u / (1 - u) * mag + 1e-30) << i;
    }
  }
}

TEST(Dist, EveryRankHoldsTheSameBitsAndARepeatGivesThem) {
  std::vector<float> a = filled(5000), b = filled(5000);
  dist::allreduce_sum(a.data(), a.size());
  dist::allreduce_sum(b.data(), b.size());
  ASSERT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float)));
  std::vector<float> root = a;
  dist::broadcast(root.data(), root.size() * sizeof(float), 0);
  EXPECT_EQ(0, std::memcmp(a.data(), root.data(), a.size() * sizeof(float))) << dist::describe();
  std::vector<double> d(300);
  for (size_t i = 0; i < d.size(); ++i) d[i] = static_cast<double>(dist::rank() + 1) * static_cast<double>(i);
  dist::allreduce_sum(d.data(), d.size());
  const double R = dist::size();
  for (size_t i = 0; i < d.size(); ++i) ASSERT_EQ(d[i], R * (R + 1) / 2 * static_cast<double>(i)) << i;
}

TEST(Dist, BroadcastFromAnyRootAndTheSentVolume) {
  const int R = dist::size(), root = R - 1;
  std::vector<int> v(1000, dist::rank() == root ? 42 : -1);
  dist::broadcast(v.data(), v.size() * sizeof(int), root);
  for (int x : v) ASSERT_EQ(x, 42);
  EXPECT_THROW(dist::broadcast(v.data(), 4, R), Error);
  // The ring sends 2 (R - 1) chunks of about n / R elements: exactly the chunk lengths it sent.
  dist::reset_comm_stats();
  const size_t big = 10000;  // 40 kB: the ring
  std::vector<float> g = filled(big);
  dist::allreduce_sum(g.data(), g.size());
  dist::CommStats st = dist::comm_stats();
  if (R == 1) {
    EXPECT_EQ(st.bytes_sent, 0u);
  } else {
    EXPECT_EQ(st.messages, static_cast<uint64_t>(2 * (R - 1)));
    EXPECT_NEAR(static_cast<double>(st.bytes_sent), 2.0 * (R - 1) / R * big * sizeof(float), 2.0 * R * sizeof(float));
    EXPECT_EQ(st.reductions, 1u);
  }
  // The tree: log2 p whole-buffer exchanges on ranks below p (one more to unfold for the first
  // R - p of them), a single send on the others.
  dist::reset_comm_stats();
  std::vector<float> small = filled(1000);
  dist::allreduce_sum(small.data(), small.size());
  st = dist::comm_stats();
  int p = 1, levels = 0;
  while (p * 2 <= R) p *= 2, ++levels;
  const int r = dist::rank();
  const uint64_t msgs = R == 1 ? 0 : r >= p ? 1 : static_cast<uint64_t>(levels + (r < R - p ? 1 : 0));
  EXPECT_EQ(st.messages, msgs) << dist::describe();
  EXPECT_EQ(st.bytes_sent, msgs * 1000 * sizeof(float));
  dist::barrier();
}

TEST(Dist, DescribesItsPlace) {
  if (dist::size() == 1) {
    EXPECT_EQ(dist::describe(), "single process");
    EXPECT_EQ(dist::rank(), 0);
  } else {
    EXPECT_EQ(dist::describe(), "rank " + std::to_string(dist::rank()) + " of " + std::to_string(dist::size()));
  }
}

}  // namespace
}  // namespace evn

int main(int argc, char** argv) {
  evn::dist::init(&argc, &argv);
  ::testing::InitGoogleTest(&argc, argv);
  if (evn::dist::rank() != 0) {  // one rank's report is enough; failures still set the exit code
    auto& listeners = ::testing::UnitTest::GetInstance()->listeners();
    delete listeners.Release(listeners.default_result_printer());
  }
  return RUN_ALL_TESTS();
}
