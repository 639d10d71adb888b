#include "train/data_parallel.h"

#include <algorithm>

#include "autograd/ops.h"
#include "core/batchnorm.h"
#include "core/dist.h"
#include "core/error.h"

namespace evn::train {

Shard world_shard() { return {dist::rank(), dist::size()}; }

void sum_over_ranks(std::vector<double>& v) {
  if (dist::size() > 1 && !v.empty()) dist::allreduce_sum(v.data(), v.size());
}

std::vector<double> mean_shares(const std::vector<double>& local_counts) {
  std::vector<double> global = local_counts;
  sum_over_ranks(global);
  std::vector<double> share(local_counts.size());
  for (size_t t = 0; t < share.size(); ++t) share[t] = global[t] > 0 ? local_counts[t] / global[t] : 0.0;
  return share;
}

size_t allreduce_gradients(const std::vector<ag::Var>& params) {
  if (dist::size() == 1) return 0;
  size_t n = 0;
  for (const ag::Var& p : params) n += static_cast<size_t>(p.value().numel());
  // The gradients, then one flag per parameter (1 where this rank has its gradient).
  std::vector<float> buf(n + params.size(), 0.0f);
  size_t at = 0;
  for (size_t i = 0; i < params.size(); ++i) {
    const Tensor& g = params[i].grad();
    const size_t k = static_cast<size_t>(params[i].value().numel());
    if (g.defined()) {
      if (static_cast<size_t>(g.numel()) != k)
        fail("allreduce_gradients", "parameter ", i, ": gradient of ", g.numel(), " values for ", k, " weights");
      std::copy(g.data(), g.data() + k, buf.begin() + static_cast<std::ptrdiff_t>(at));
      buf[n + i] = 1.0f;
    }
    at += k;
  }
  dist::allreduce_sum(buf.data(), buf.size());
  at = 0;
  for (size_t i = 0; i < params.size(); ++i) {
    const size_t k = static_cast<size_t>(params[i].value().numel());
    if (buf[n + i] > 0) {
      ag::Var p = params[i];
      Tensor& g = p.grad();
      if (!g.defined()) g = Tensor(params[i].value().shape());
      std::copy(buf.begin() + static_cast<std::ptrdiff_t>(at), buf.begin() + static_cast<std::ptrdiff_t>(at + k), g.data());
    }
    at += k;
  }
  return buf.size() * sizeof(float);
}

ag::Var anchored_loss(const ag::Var& loss, std::initializer_list<ag::Var> outputs) {
  ag::Var anchor;
  for (const ag::Var& o : outputs) {
    if (!o.defined() || !o.requires_grad()) continue;
    const ag::Var z = ag::scale(ag::sum(o), 0.0f);
    anchor = anchor.defined() ? ag::add(anchor, z) : z;
  }
  if (!anchor.defined()) return loss;
  return loss.defined() && loss.requires_grad() ? ag::add(anchor, loss) : anchor;
}

namespace {
void reduce_channel_sums(double* sums, size_t n) { dist::allreduce_sum(sums, n); }
}  // namespace

SyncBatchNormScope::SyncBatchNormScope() : active_(dist::size() > 1) {
  if (active_) set_channel_sum_reducer(&reduce_channel_sums);
}
SyncBatchNormScope::~SyncBatchNormScope() {
  if (active_) set_channel_sum_reducer(nullptr);
}

}  // namespace evn::train
