#pragma once
// Data-parallel training over MPI ranks (`mpirun -n R evnexus train ...`, core/dist.h). Every rank
// holds the whole model and trains a contiguous shard of every global batch; the one-process run
// and an R-rank run see the same global batches in the same sample order. Per step:
//   - BatchNorm's per-channel sums go over all ranks (SyncBatchNorm, both memory modes), so the
//     statistics and their gradients are those of the global batch;
//   - each loss term is the rank's share of the global batch mean: local mean x local count /
//     global count (mean_shares), so the ranks' gradients sum to the one-process gradient;
//   - the gradients are summed over the ranks in one deterministic ring all-reduce
//     (allreduce_gradients), then every rank takes the same optimizer step: weights, moments and
//     EMA stay identical without ever being sent.
// The results match one process to float reduction order (sums in another association), and a
// run with R ranks repeats bit for bit.
#include <cstdint>
#include <initializer_list>
#include <string>
#include <vector>

#include "autograd/var.h"

namespace evn::train {

// Rank `rank` of `ranks` trains samples [begin(B), end(B)) of a global batch of B: contiguous, in
// rank order, sizes differing by at most one.
struct Shard {
  int rank = 0, ranks = 1;
  int64_t begin(int64_t batch) const { return batch * rank / ranks; }
  int64_t end(int64_t batch) const { return batch * (rank + 1) / ranks; }
  int64_t size(int64_t batch) const { return end(batch) - begin(batch); }
  bool whole() const { return ranks == 1; }
};
// This process's shard of the MPI world (whole without a launcher).
Shard world_shard();

// In place, every rank: v[i] = sum over ranks (double, fixed order). One rank: unchanged.
void sum_over_ranks(std::vector<double>& v);
// Per loss term t, this rank's share local_counts[t] / sum over ranks of local_counts[t] (0 where
// the global batch has none). The normaliser each term divides by (masked cells, labels, pixels)
// is its count.
std::vector<double> mean_shares(const std::vector<double>& local_counts);

// Sums every parameter's gradient over the ranks in one buffer (a gradient undefined on a rank
// counts as zero; it stays undefined only if it is undefined on every rank, as in one process).
// Returns the bytes of gradient each rank contributed.
size_t allreduce_gradients(const std::vector<ag::Var>& params);

// The loss to backpropagate on a rank: zero-weighted sums of the network's outputs (in the given
// order) added before `loss`. The backward then reaches every network node, on every rank, in the
// same order whatever the loss's data-dependent shape (empty masks, no labels on this shard):
// SyncBatchNorm's reductions must pair up across the ranks. Adds exact zeros to the gradients.
ag::Var anchored_loss(const ag::Var& loss, std::initializer_list<ag::Var> outputs);

// While alive and the world has more than one rank, BatchNorm's kernels sum their statistics over
// the ranks (core/batchnorm.h set_channel_sum_reducer).
class SyncBatchNormScope {
 public:
  SyncBatchNormScope();
  ~SyncBatchNormScope();
  SyncBatchNormScope(const SyncBatchNormScope&) = delete;
  SyncBatchNormScope& operator=(const SyncBatchNormScope&) = delete;

 private:
  bool active_ = false;
};

}  // namespace evn::train
