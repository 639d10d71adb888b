// BatchNorm over a batch split between processes (core/batchnorm.h set_channel_sum_reducer), in
// one process: two threads play two ranks, each with its half of the batch, and a rendezvous
// reducer sums their per-channel sums the way dist's all-reduce does between processes. Every
// kernel must then give what it gives on the whole batch: the same outputs and input gradients
// (to double-sum association), and per-channel gradients whose two shares add up to the whole.
#include <gtest/gtest.h>

#include <condition_variable>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include "core/batchnorm.h"
#include "core/pool.h"
#include "core/relu_batchnorm.h"
#include "tests/common/test_util.h"

namespace evn {
namespace {

using test::all_close;
using test::random_tensor;

// Two parties meet at each call; both leave with the element-wise sum (a fixed order: party 0's
// values first, as the ring would for two ranks).
struct Rendezvous {
  std::mutex m;
  std::condition_variable cv;
  std::vector<double> sum;
  int arrived = 0, left = 0;
  uint64_t round = 0;
  void reduce(double* v, size_t n) {
    std::unique_lock<std::mutex> lk(m);
    cv.wait(lk, [&] { return left == 0; });  // the previous round has emptied
    const uint64_t r = round;
    if (arrived == 0) sum.assign(v, v + n);
    else
      for (size_t i = 0; i < n; ++i) sum[i] += v[i];
    if (++arrived == 2) {
      left = 2;
      ++round;
      cv.notify_all();
    } else {
      cv.wait(lk, [&] { return round != r; });
    }
    std::copy(sum.begin(), sum.end(), v);
    if (--left == 0) {
      arrived = 0;
      cv.notify_all();
    }
  }
};
Rendezvous* g_meet = nullptr;
void meet(double* v, size_t n) { g_meet->reduce(v, n); }

// Runs f(0) and f(1) on two threads with the rendezvous reducer set.
void as_two_ranks(const std::function<void(int)>& f) {
  Rendezvous r;
  g_meet = &r;
  set_channel_sum_reducer(&meet);
  std::thread t0(f, 0), t1(f, 1);
  t0.join();
  t1.join();
  set_channel_sum_reducer(nullptr);
  g_meet = nullptr;
}

template <class T>
TensorT<T> rows(const TensorT<T>& x, int64_t a, int64_t b) {
  Shape s = x.shape();
  const int64_t per = x.numel() / s[0];
  s[0] = b - a;
  TensorT<T> out(s);
  std::copy(x.data() + a * per, x.data() + b * per, out.data());
  return out;
}

// Shard k of a batch of 5: images [0, 2) and [2, 5) (unequal on purpose).
const int64_t kCut[3] = {0, 2, 5};

TEST(SyncBatchNorm, ForwardOverShardsEqualsTheWholeBatch) {
  Rng rng(5);
  const Shape s{5, 3, 6, 7};
  const Tensor x = random_tensor<float>(s, rng, -1, 3), g = random_tensor<float>({3}, rng, 0.5, 1.5),
               b = random_tensor<float>({3}, rng);
  const BatchNormParams p;
  Tensor y(s), mean({3}), is({3}), rm = Tensor::full({3}, 0.5f), rv = Tensor::full({3}, 2.f);
  batchnorm2d_train_forward(x, g, b, p, y, mean, is, &rm, &rv);
  Tensor ys[2], means[2], iss[2], rms[2], rvs[2];
  as_two_ranks([&](int k) {
    const Tensor xk = rows(x, kCut[k], kCut[k + 1]);
    ys[k] = Tensor(xk.shape());
    means[k] = Tensor({3});
    iss[k] = Tensor({3});
    rms[k] = Tensor::full({3}, 0.5f);
    rvs[k] = Tensor::full({3}, 2.f);
    batchnorm2d_train_forward(xk, g, b, p, ys[k], means[k], iss[k], &rms[k], &rvs[k]);
  });
  for (int k = 0; k < 2; ++k) {
    EXPECT_TRUE(all_close(ys[k], rows(y, kCut[k], kCut[k + 1]), 1e-6, 1e-6)) << "shard " << k;
    EXPECT_TRUE(all_close(means[k], mean, 1e-6, 1e-7));
    EXPECT_TRUE(all_close(iss[k], is, 1e-6, 1e-7));
    EXPECT_TRUE(all_close(rms[k], rm, 1e-6, 1e-7));  // the running stats: the whole batch's, unbiased by its count
    EXPECT_TRUE(all_close(rvs[k], rv, 1e-6, 1e-7));
  }
  // A shard's own statistics differ from the whole batch's: the reducer is what makes them agree.
  Tensor yl(rows(x, 0, 2).shape()), ml({3}), il({3});
  batchnorm2d_train_forward(rows(x, 0, 2), g, b, p, yl, ml, il, static_cast<Tensor*>(nullptr), static_cast<Tensor*>(nullptr));
  EXPECT_FALSE(all_close(ml, mean, 1e-3, 1e-3));
}

// The statistics from the conv epilogue's sums (batchnorm2d_train_stats) over shards: one
// reduction of the sums and the count gives the whole batch's mean, invstd, affine and running stats.
TEST(SyncBatchNorm, StatisticsFromSumsOverShardsEqualTheWholeBatch) {
  Rng rng(6);
  const Shape s{5, 3, 6, 7};
  const Tensor x = random_tensor<float>(s, rng, -1, 3), g = random_tensor<float>({3}, rng, 0.5, 1.5),
               b = random_tensor<float>({3}, rng);
  auto sums_of = [](const Tensor& t) {
    const int64_t N = t.dim(0), C = t.dim(1), HW = t.dim(2) * t.dim(3);
    std::vector<double> v(static_cast<size_t>(2 * C), 0.0);
    for (int64_t n = 0; n < N; ++n)
      for (int64_t c = 0; c < C; ++c)
        for (int64_t i = 0; i < HW; ++i) {
          const double e = t[(n * C + c) * HW + i];
          v[static_cast<size_t>(2 * c)] += e, v[static_cast<size_t>(2 * c + 1)] += e * e;
        }
    return v;
  };
  const BatchNormParams p;
  Tensor mean({3}), is({3}), sc({3}), sh({3}), rm = Tensor::full({3}, 0.5f), rv = Tensor::full({3}, 2.f);
  const std::vector<double> whole = sums_of(x);
  batchnorm2d_train_stats(whole.data(), 5 * 42, g, b, p, mean, is, &rm, &rv, sc, sh);
  Tensor means[2], iss[2], scs[2], shs[2], rms[2], rvs[2];
  as_two_ranks([&](int k) {
    const Tensor xk = rows(x, kCut[k], kCut[k + 1]);
    const std::vector<double> part = sums_of(xk);
    means[k] = Tensor({3}), iss[k] = Tensor({3}), scs[k] = Tensor({3}), shs[k] = Tensor({3});
    rms[k] = Tensor::full({3}, 0.5f), rvs[k] = Tensor::full({3}, 2.f);
    batchnorm2d_train_stats(part.data(), xk.dim(0) * 42, g, b, p, means[k], iss[k], &rms[k], &rvs[k], scs[k], shs[k]);
  });
  for (int k = 0; k < 2; ++k)
    for (auto [got, want] : {std::pair{&means[k], &mean}, {&iss[k], &is}, {&scs[k], &sc}, {&shs[k], &sh}, {&rms[k], &rm}, {&rvs[k], &rv}})
      EXPECT_TRUE(all_close(*got, *want, 1e-6, 1e-7)) << "shard " << k;
}

TEST(SyncBatchNorm, BackwardsOverShardsEqualTheWholeBatch) {
  Rng rng(9);
  const Shape s{5, 3, 6, 8}, ps{5, 3, 3, 4};
  Tensor x = random_tensor<float>(s, rng, -0.5, 1.5);
  for (int64_t i = 0; i < x.numel(); ++i) x[i] = std::max(x[i], 0.f);  // a ReLU output
  const Tensor dy = random_tensor<float>(s, rng), gp = random_tensor<float>(ps, rng),
               gamma = random_tensor<float>({3}, rng, 0.5, 1.5), beta = random_tensor<float>({3}, rng);
  Tensor y(s), mean({3}), is({3});
  batchnorm2d_train_forward(x, gamma, beta, BatchNormParams{}, y, mean, is, static_cast<Tensor*>(nullptr), static_cast<Tensor*>(nullptr));
  Tensor pooled(ps);
  TensorT<uint8_t> am(ps);
  maxpool2x2_forward(y, pooled, am);
  // The whole batch: plain BN backward, fused ReLU + BN, fused with the pool.
  Tensor dx(s), dg({3}), db({3}), dz(s), dg2({3}), db2({3}), dbias({3}), dzp(s), dg3({3}), db3({3}), dbias3({3});
  batchnorm2d_train_backward(x, dy, gamma, mean, is, dx, dg, db);
  relu_batchnorm_train_backward(x, dy, gamma, mean, is, dz, dg2, db2, &dbias);
  relu_batchnorm_pool_train_backward(x, gp, am, gamma, mean, is, dzp, dg3, db3, &dbias3);
  struct Out {
    Tensor dx, dg, db, dz, dg2, db2, dbias, dzp, dg3, db3, dbias3;
  } o[2];
  as_two_ranks([&](int k) {
    const int64_t a = kCut[k], e = kCut[k + 1];
    const Tensor xk = rows(x, a, e), dyk = rows(dy, a, e), gk = rows(gp, a, e);
    const TensorT<uint8_t> amk = rows(am, a, e);
    Out& r = o[k];
    r.dx = Tensor(xk.shape()), r.dz = Tensor(xk.shape()), r.dzp = Tensor(xk.shape());
    for (Tensor* t : {&r.dg, &r.db, &r.dg2, &r.db2, &r.dbias, &r.dg3, &r.db3, &r.dbias3}) *t = Tensor({3});
    batchnorm2d_train_backward(xk, dyk, gamma, mean, is, r.dx, r.dg, r.db);
    relu_batchnorm_train_backward(xk, dyk, gamma, mean, is, r.dz, r.dg2, r.db2, &r.dbias);
    relu_batchnorm_pool_train_backward(xk, gk, amk, gamma, mean, is, r.dzp, r.dg3, r.db3, &r.dbias3);
  });
  auto sum2 = [](const Tensor& u, const Tensor& v) {
    Tensor t(u.shape());
    for (int64_t i = 0; i < t.numel(); ++i) t[i] = u[i] + v[i];
    return t;
  };
  for (int k = 0; k < 2; ++k) {
    const int64_t a = kCut[k], e = kCut[k + 1];
    EXPECT_TRUE(all_close(o[k].dx, rows(dx, a, e), 1e-5, 1e-6)) << "shard " << k;
    EXPECT_TRUE(all_close(o[k].dz, rows(dz, a, e), 1e-5, 1e-6)) << "shard " << k;
    EXPECT_TRUE(all_close(o[k].dzp, rows(dzp, a, e), 1e-5, 1e-6)) << "shard " << k;
  }
  // dgamma, dbeta and the conv bias gradient: each shard's share; the trainer sums them over the ranks.
  EXPECT_TRUE(all_close(sum2(o[0].dg, o[1].dg), dg, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].db, o[1].db), db, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].dg2, o[1].dg2), dg2, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].db2, o[1].db2), db2, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].dbias, o[1].dbias), dbias, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].dg3, o[1].dg3), dg3, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].db3, o[1].db3), db3, 1e-5, 1e-6));
  EXPECT_TRUE(all_close(sum2(o[0].dbias3, o[1].dbias3), dbias3, 1e-5, 1e-6));
  EXPECT_FALSE(all_close(o[0].dg, dg, 1e-3, 1e-3));  // a share is not the whole
}

}  // namespace
}  // namespace evn
