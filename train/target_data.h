#pragma once
// Unaligned, unlabeled target sequences for stage-2 self-distillation (METHOD.md A6): only events
// and frames are read -- poses, depth, calibration and task lists never are. Layouts:
//   TUM-VIE  <seq>-events_left.h5 (/events/{x,y,t,p}, /ms_to_idx) with left_images/ and
//            image_timestamps_left.txt beside it or in <seq>-vi_gt_data/ (real and simulated alike)
//   MVSEC    <seq>_data.hdf5 (davis/left/events, image_raw, image_raw_ts)
// A sample is an event slice [t_k - window, t_k) ending at frame k's timestamp and a frame j != k of
// the same sequence (|j - k| in [min_gap, max_gap]): the two views are neither aligned nor simultaneous.
// Pixels: x right, y down, each modality in its own sensor's raw geometry.

#include <array>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "core/rng.h"
#include "events/event_stream.h"

namespace evn::train {

struct TargetDataOptions {
  int64_t window_us = 20'000;  // A6: 20 ms TUM-VIE-like, 400 ms MVSEC-like
  int min_gap = 1, max_gap = 4;  // frames between the event slice's frame and the frame shown
  bool progress = true;
  void check() const;
};

struct TargetSample {
  int sequence = 0;
  int64_t event_frame = 0, frame = 0;  // k (the slice ends at its timestamp) and j
};

class TargetSequences {
 public:
  // Every sequence of either layout in each root (a directory searched three levels deep).
  TargetSequences(const std::vector<std::string>& roots, const TargetDataOptions& o);
  // Slices: one per frame whose window lies within the recording (the sample's k).
  size_t size() const { return slices_.size(); }
  // Slice i with a frame drawn from rng at a gap in [min_gap, max_gap] (before or after k).
  TargetSample sample(size_t i, Rng& rng) const;
  events::EventStream events(const TargetSample& s) const;  // thread-safe; width x height of the event sensor
  cv::Mat frame(int sequence, int64_t j) const;              // 8-bit grey; thread-safe
  int sequences() const { return static_cast<int>(seqs_.size()); }
  int event_width(int s) const { return seqs_.at(static_cast<size_t>(s)).ev_w; }
  int event_height(int s) const { return seqs_.at(static_cast<size_t>(s)).ev_h; }
  int min_event_width() const { return min_w_; }
  int min_event_height() const { return min_h_; }
  const std::string& name(int s) const { return seqs_.at(static_cast<size_t>(s)).name; }
  // Sequences (name, layout, sensor, frames, slices) and totals.
  const nlohmann::ordered_json& summary() const { return summary_; }

 private:
  struct Sequence {
    std::string name, layout, event_file, frames;  // frames: the left_images/ directory or the MVSEC file
    int ev_w = 0, ev_h = 0;
    std::vector<int64_t> frame_t;
    std::vector<std::string> images;  // TUM-VIE: the sorted image files
    // MVSEC layout (no ms_to_idx): frame k's slice is events [window[k][0], window[k][1]), found
    // in one pass at indexing instead of a chunk-decoding binary search per sample.
    std::vector<std::array<int64_t, 2>> window;
  };
  struct Slice {
    int sequence;
    int64_t frame;
  };
  TargetDataOptions o_;
  std::vector<Sequence> seqs_;
  std::vector<Slice> slices_;
  int min_w_ = 0, min_h_ = 0;
  nlohmann::ordered_json summary_;
};

}  // namespace evn::train
