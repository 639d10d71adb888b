#pragma once
// Aligned event/frame pairs for stage-1 pretraining (METHOD.md A5): frame k of a sequence and the
// events of the `window_us` before its timestamp, [t_k - window, t_k), on the same pixel array.
// Layouts: MVSEC HDF5 (<seq>_data.hdf5 with davis/left/events f64 [N,4], image_raw u8 [M,H,W],
// image_raw_ts f64 [M] seconds) -- real MVSEC and the simulator's DAVIS rig alike; and AEDAT 4.0
// files with a frames stream (COESOT's <video>/<video>.aedat4: the DAVIS346's events and APS
// frames, each frame at its Frame timestamp; color frames as grey). Frames whose
// window starts before the sequence's first event are skipped, and, with the filter on, frames whose
// Laplacian variance is under the threshold (blurred or textureless: the teacher has nothing to teach).
// Pixels: x right, y down, both modalities in the sensor's raw (unrectified) geometry.
#include <array>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "core/rng.h"
#include "core/tensor.h"
#include "events/aedat4_frames.h"
#include "events/event_stream.h"

namespace evn::train {

struct AlignedPairOptions {
  int64_t window_us = 100'000;
  bool laplacian_filter = true;
  double laplacian_threshold = 100;
  bool progress = true;
  void check() const;
};

// Variance of the 3x3 Laplacian (cv::Laplacian, ksize 1: [0 1 0; 1 -4 1; 0 1 0]) of an 8-bit grey
// frame, border reflected, population variance.
double laplacian_variance(const cv::Mat& gray);

struct AlignedPair {
  std::string sequence;  // the data file, relative to its root
  int64_t frame_index = 0, t_us = 0;
  cv::Mat frame;               // 8-bit grey
  events::EventStream events;  // [t_us - window, t_us), width x height of the frame
};

class AlignedPairs {
 public:
  // Every *_data.hdf5 and every .aedat4 with frames in each root (a file, or a directory searched
  // three levels deep), sorted.
  AlignedPairs(const std::vector<std::string>& roots, const AlignedPairOptions& o);
  size_t size() const { return index_.size(); }
  AlignedPair load(size_t i) const;  // thread-safe (HDF5 is built thread-safe; each call opens its files)
  int min_width() const { return min_w_; }
  int min_height() const { return min_h_; }
  // Sequences, frames, pairs kept, dropped for missing history and by the filter (with the fraction).
  const nlohmann::ordered_json& summary() const { return summary_; }

 private:
  struct Sequence {
    std::string file, name;
    int width = 0, height = 0;
    std::vector<events::Aedat4FrameInfo> aedat4;  // AEDAT 4.0 sequences: their frames (MVSEC: empty)
  };
  static cv::Mat frame_of(const Sequence& s, int64_t k);
  struct Entry {
    int sequence;
    int64_t frame, t_us;
    std::array<int64_t, 2> rows;  // MVSEC layout: the window's events by index, found at indexing
  };
  AlignedPairOptions o_;
  std::vector<Sequence> seqs_;
  std::vector<Entry> index_;
  int min_w_ = 0, min_h_ = 0;
  nlohmann::ordered_json summary_;
};

// Synchronized augmentation of a pair (A5): a crop x crop window at (x0, y0) and independent
// horizontal / vertical flips, applied identically to both modalities' [C, H, W] tensors.
struct PairAugmentation {
  int x0 = 0, y0 = 0;
  bool flip_x = false, flip_y = false;
};
PairAugmentation sample_pair_augmentation(int width, int height, int crop, bool flips, Rng& rng);
// out[c, y, x] = in[c, y0 + (flip_y ? crop-1-y : y), x0 + (flip_x ? crop-1-x : x)]
Tensor crop_flip(const Tensor& chw, const PairAugmentation& a, int crop);

}  // namespace evn::train
