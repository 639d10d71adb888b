#pragma once
// Keypoint post-processing shared by SuperPoint and the event branch (METHOD.md A2, B 1.1-1.2).
// Conventions: keypoints are (x, y) image pixels with integer values at pixel centres (OpenCV,
// geometry/camera.h); score maps are [H, W]; descriptors are L2-normalised. Descriptor sampling
// uses LightGlue's convention for both networks: a keypoint x (pixels of the padded input) reads
// the 1/8 map at u = (x - 3.5) (w - 1) / (8 w - 4.5) (align_corners=True grid_sample, zeros outside).
#include <cstdint>

#include "core/pad.h"
#include "core/tensor.h"
#include "nn/event_branch.h"
#include "nn/superpoint.h"

namespace evn::nn {

struct KeypointOptions {
  int nms_radius = 4;      // LightGlue simple_nms: (2r + 1)^2 max-pool suppression, 2 rounds
  int border = 4;          // pixels removed at each edge of the (unpadded) image
  int top_k = 1024;        // keep the k highest; <= 0 keeps all
  float threshold = 0.f;   // keep scores strictly above this
  void check() const;
};

// logits [65, h, w] -> [8h, 8w]: softmax over the 65 channels, dustbin dropped, depth-to-space
// (channel c = 8 dy + dx goes to pixel (8 i + dy, 8 j + dx), as pixel_shuffle).
Tensor score_map(const Tensor& logits);
// LightGlue's simple_nms on [H, W] (non-maxima set to 0).
Tensor simple_nms(const Tensor& scores, int radius);
Tensor simple_nms_reference(const Tensor& scores, int radius);  // direct loops, for tests
// 3x3 binary dilation of a 0/1 mask [H, W] (EI-Nexus: box filter then > 0).
Tensor dilate3x3(const Tensor& mask);

struct Keypoints {
  Tensor keypoints;    // [N, 2] (x, y)
  Tensor scores;       // [N]
  Tensor descriptors;  // [N, D], L2-normalised
};

// Keypoints of a score map (already masked): border, NMS, threshold, top-k (ties: lower row,
// then lower column first, so the result is deterministic), sorted by decreasing score.
Keypoints detect(const Tensor& scores, const KeypointOptions& o);
// desc [D, h, w] at keypoints [N, 2] given in pixels of the unpadded input (plus the padding's
// left/top); returns [N, D] L2-normalised. The extractors pass the L2-normalised map (LightGlue).
Tensor sample_descriptors(const Tensor& desc, const Tensor& keypoints, double pad_left, double pad_top);

// One image's features, unpadded to the input size: keypoints/scores/descriptors, and the dense
// maps: logits [65, H/8, W/8], score_map [H, W], descriptor_map [256, H/8, W/8] (L2-normalised).
// The 1/8 maps are the padded network's; they correspond to the input only when H and W are
// multiples of 8 (else they cover the padded frame).
struct Features {
  int width = 0, height = 0;
  Keypoints kp;
  Tensor logits, score_map, descriptor_map;
};

// How far `test` (e.g. bf16) reproduces `ref` (fp32) on the same input: the share of ref's
// keypoints that have a test keypoint within `radius` pixels, and over those pairs (nearest test
// keypoint) the mean and minimum cosine of the two descriptors.
struct FeatureAgreement {
  int64_t ref_keypoints = 0, test_keypoints = 0, matched = 0;
  double share_within_radius = 0, descriptor_cosine_mean = 0, descriptor_cosine_min = 0;
};
FeatureAgreement feature_agreement(const Features& ref, const Features& test, double radius = 1.0);

// SuperPoint on a grayscale image [H, W] with values in [0, 1] (pixel / 255).
Features extract_superpoint(SuperPoint& net, const Tensor& gray, const KeypointOptions& o);
// The event branch on its 17-channel input [17, H, W] (16 voxel bins, then the binary mask):
// scores are zeroed outside the 3x3-dilated event mask.
Features extract_events(EventBranch& net, const Tensor& input, const KeypointOptions& o);

// Building blocks of the extractors (shared with the fast path, nn/inference.h): padding to a
// multiple of 8 (grey replicate; voxel bins replicate, mask zero), and the post-processing of the
// padded network's logits [65, h, w] and raw descriptors [D, h, w] into unpadded Features.
Tensor pad_gray(const Tensor& gray, Padding* p);          // [H, W] -> [1, 1, Hp, Wp]
Tensor pad_event_input(const Tensor& in, Padding* p);     // [C, H, W] -> [1, C, Hp, Wp]
Features finish_features(const Tensor& logits, const Tensor& raw_desc, const Padding& p, int64_t H, int64_t W,
                         const Tensor* mask, const KeypointOptions& o);

}  // namespace evn::nn
