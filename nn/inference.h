#pragma once
// The embedded path: forward-only networks without the tape. Eval-mode BatchNorm becomes a
// per-channel affine fused into the convolution's output stage (after the ReLU, as the event
// branch's Conv -> ReLU -> BN blocks order it) or is folded into the weights (the 1x1 heads, where
// no ReLU intervenes); conv + bias + ReLU run fused; weights are packed once; activation buffers
// are allocated for the first input size and reused.
// Sparse event path: an input pixel whose 17 channels are all zero (no event near it) feeds a
// constant into the network, so away from the events every layer's output is a fixed pattern per
// channel: constant after a direct layer, 2-periodic after a Winograd one (each position of a 2x2
// tile rounds its own way). Each backbone layer computes only what its input's non-pattern region
// reaches (direct: the pixels in a 3x3 dilation; Winograd: the 2x2 tiles whose 4x4 patch touches
// it; plus the image border where a non-zero pattern meets the zero padding) and writes only
// those; the pattern is filled in later, and only where the next layer reads. It switches to the
// dense kernel once over 70% of the pixels (tiles) are reached. A Winograd layer followed by the
// max-pool (l1.1; l2.1 and l3.1 in fp32) computes the pool in its output stage, in both paths,
// never writing its full-resolution map. The outputs equal the dense path's exactly (same kernels,
// same summation order per output).
#include <algorithm>
#include <functional>
#include <vector>

#include "core/conv_inference.h"
#include "nn/event_branch.h"
#include "nn/keypoints.h"
#include "nn/superpoint.h"

namespace evn::nn {

struct InferenceOutput {
  Tensor features, logits, descriptors;  // [128|65|256, H/8, W/8], raw descriptors
};

struct SparseStats {
  std::vector<double> computed_fraction;  // per backbone conv: pixels computed / pixels
};

class FastEventBranch {
 public:
  // Copies the weights (eval-mode statistics); prec: the convolutions' GEMM precision.
  explicit FastEventBranch(EventBranch& net, Precision prec = Precision::kFp32);
  // Takes net's current weights (as the constructor), keeping the activation buffers: a network whose
  // weights change each step (an EMA teacher) reloads without faulting in fresh buffers.
  void load(EventBranch& net, Precision prec = Precision::kFp32);
  // x [17, H, W], H and W multiples of 8 (already padded). The outputs are this object's buffers,
  // overwritten by the next run (a Tensor copy shares its storage: clone() to keep one).
  const InferenceOutput& run(const Tensor& x, bool sparse = true, SparseStats* stats = nullptr);
  int64_t in_channels() const { return in_channels_; }
  // bf16 only: the dense kernel runs l1.0 and l1.1 on Winograd F(4x4, 3x3) (default on; load());
  // off, on F(2x2) like the sparse path, which then equals it bit for bit. No effect in fp32.
  void set_dense_winograd4(bool on);
  bool dense_winograd4() const { return dense_f4_ && l1a_f4_.uses_winograd4() && l1b_f4_.uses_winograd4(); }
  // The dense path runs l1.0, l1.1 and its pool in bands of `rows` full-resolution rows (a multiple
  // of 4; 0 = the whole map at once) on maps of at least min_pixels (H x W): no full-resolution map
  // is held, and the outputs equal the unbanded ones bit for bit. Default 64 rows from 2^19 pixels.
  void set_band_rows(int64_t rows, int64_t min_pixels = 0);
  // bf16: each bf16 3x3 layer (l2.0 .. l4.1, the descriptor head's first) rounds its input
  // centred on its channels' means (InferenceConv::set_input_offsets, channel_offsets; the sparse
  // path gets the dense path's bits). Default on; kept across load().
  void set_centred(bool on);
  bool centred() const { return centred_; }

 private:
  void dense_front(const Tensor& x, float* y);  // x [C, H, W] -> l1.1's pooled output y [64, H/2, W/2]
  const InferenceConv& dense_layer(int k) const;  // what the dense path runs for l1.0 (k 0) or l1.1 (1)
  int64_t in_channels_;
  std::vector<InferenceConv> backbone_;  // l1.0 l1.1 | l2.0 l2.1 | l3.0 l3.1 | l4.0 l4.1
  InferenceConv l1a_f4_, l1b_f4_;        // l1.0, l1.1 on F(4x4) for the dense bf16 path (empty in fp32)
  bool dense_f4_ = true, centred_ = true;
  InferenceConv det1_, det2_, des1_, des2_;
  int64_t band_rows_ = 64, band_min_pixels_ = int64_t{1} << 19;
  Tensor a_, b_, head_;  // reused buffers (block cache: no zero fill, no page faults after the first run)
  Tensor band_in_, band1_, band2_;  // the dense path's bands: input rows, l1.0 rows, pooled l1.1 rows
  InferenceOutput out_;
};

// The two full-resolution layers (conv1a, conv1b, then the first max-pool) run in bands of
// output rows with a 2-row halo, and the two half-resolution ones (conv2a, conv2b, the second
// max-pool) follow each band in a sliding window of rows, so no full- or half-resolution map is
// ever held: at 1024x1024 that is 2 x 256 MB + 2 x 64 MB of buffers avoided, for 4 rows of conv1a
// recomputed per band. The outputs equal the unbanded network's bit for bit (every output row sees
// the same inputs and kernel).
class FastSuperPoint {
 public:
  // height, width (padded input size, optional): the buffers for that size are allocated and their
  // fresh pages faulted in on a second thread while the weights are packed, so a one-shot process
  // does not pay the faults inside its one run.
  explicit FastSuperPoint(SuperPoint& net, Precision prec = Precision::kFp32, int64_t height = 0, int64_t width = 0);
  const InferenceOutput& run(const Tensor& x);  // x [1, H, W] (grey / 255), multiples of 8; as above, reused buffers
  void set_band_rows(int64_t rows);  // a multiple of 4; 0 = the whole image in one band (for tests)
  // One shot (a process that runs the network once): run() hands its work buffers back to the
  // block cache at the end (the outputs stay), so what follows reuses their resident pages.
  void set_one_shot(bool on) { one_shot_ = on; }
  // bf16: each bf16 3x3 layer rounds its input centred (InferenceConv::set_input_offsets; default
  // on): the whole-map ones (conv3a .. conv4b, convDa) on their channels' means, the banded ones
  // (conv1b, conv2a, conv2b), whose means are not known before the first band, on the response to
  // a flat image of the input's mean grey.
  void set_centred(bool on);
  bool centred() const { return centred_; }

 private:
  void allocate(int64_t H, int64_t W);  // every buffer run() needs for [1, H, W]
  void centre_banded(const Tensor& x);  // set_centred: conv1b's, conv2a's and conv2b's offsets for x
  int64_t band(int64_t H) const { return band_rows_ > 0 ? std::min(band_rows_, H) : H; }  // full-resolution rows per band
  static int64_t window_rows(int64_t band) { return band / 2 + 6; }  // the half-resolution window (run())
  std::vector<InferenceConv> backbone_;  // conv1a .. conv4b
  InferenceConv pa_, pb_, da_, db_;
  int64_t band_rows_ = 32;
  bool one_shot_ = false, centred_ = true;
  Tensor a_, b_, head_, band1_, band2_;
  Tensor win_p_, win_a_, win_b_;  // half-resolution windows: pool1, conv2a, conv2b outputs
  InferenceOutput out_;
};

// The extractors of keypoints.h on the fast networks (same padding, post-processing, outputs).
// mark, when given, is called after the network ("network") and after the post-processing
// ("keypoints, descriptors"): extract --timings' phases.
using PhaseMark = std::function<void(const char*)>;
Features extract_superpoint(FastSuperPoint& net, const Tensor& gray, const KeypointOptions& o, const PhaseMark& mark = {});
Features extract_events(FastEventBranch& net, const Tensor& input, const KeypointOptions& o, bool sparse = true,
                        const PhaseMark& mark = {});

}  // namespace evn::nn
